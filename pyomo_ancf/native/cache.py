"""On-disk cache for derived element code, derived models and compiled libraries, verified before use.

Deriving an element with sympy costs tens of seconds; loading the generated
source costs milliseconds.  Entries are keyed by element type, its options and
:data:`CODE_VERSION`, so changing the derivation invalidates old entries
without manual cleanup.

The directory is ``$PYOMO_ANCF_CACHE`` if set, else ``~/.cache/pyomo_ancf``.

Every entry ``NAME`` (a pickle ``<stem>.<part>.pkl`` or a shared library
``<prefix>-<hash>.so``, see :mod:`pyomo_ancf.native.build`) has a manifest ``NAME.manifest.json`` holding its file
name, size and SHA-256, written (atomically, see :mod:`pyomo_ancf.fileio`) after
the entry itself.  Before an entry is used its bytes are compared with the
manifest; a missing, truncated, overwritten or foreign entry is never handed to
:mod:`pickle` or :func:`ctypes.CDLL` (a truncated shared library there is a Bus
error that kills the process).  A damaged entry is reported with one log line
(logger ``pyomo_ancf.native.cache``, level WARNING) and rebuilt in place by the
caller.  Entries written by older versions, without a manifest, are adopted
once their content passes the caller's structural check (pickles) or rebuilt
(shared libraries).

Temporary files and build folders of writers that were killed are removed by
:func:`remove_stale`, which runs before every write.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
import re
import shutil
import time
from pathlib import Path

from pyomo_ancf import fileio

log = logging.getLogger(__name__)

#: Bump whenever a derivation or the code generator changes its output.
CODE_VERSION = "4"

MANIFEST_SUFFIX = ".manifest.json"
#: Prefix of the compiler's temporary build folders (see :mod:`pyomo_ancf.native.build`).
BUILD_PREFIX = ".ancf_c_build."
#: Temporary files and build folders older than this are removed even if their writer
#: cannot be identified (names written by older versions carry no process id) [s].
STALE_SECONDS = 3600.0

_warned: set = set()


def cache_dir() -> Path:
    """The cache directory (created on demand)."""
    root = os.environ.get("PYOMO_ANCF_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "pyomo_ancf"
    path.mkdir(parents=True, exist_ok=True)
    return path


def cache_key(kind: str, options: dict) -> str:
    """File stem for an element ``kind`` with ``options`` under the current code version."""
    text = repr((kind, sorted(options.items()), CODE_VERSION))
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    return f"{kind}-v{CODE_VERSION}-{digest}"


def warn_damaged(path: Path, reason: str):
    """The one log line for a damaged entry ``path`` (once per path and process)."""
    key = (str(path), reason)
    if key in _warned:
        return
    _warned.add(key)
    log.warning("pyomo_ancf cache: %s is damaged (%s); rebuilding it", path, reason)


# -- manifests --------------------------------------------------------------------------
def manifest_path(path: Path) -> Path:
    return Path(path).with_name(Path(path).name + MANIFEST_SUFFIX)


def _manifest_for(path: Path, data: bytes) -> str:
    return fileio.dumps_json(
        {"file": path.name, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(), "written": time.time()}
    )


def write_manifest(path: Path, data: bytes):
    """Record ``data`` (the current content of ``path``) in its manifest."""
    fileio.atomic_write(manifest_path(path), _manifest_for(Path(path), data))


def check(path: Path, data: bytes):
    """Why ``data``, read from ``path``, must not be used; ``None`` if it matches its manifest.

    Returns ``"no manifest"`` for an entry without one (written by an older version,
    or by a process killed between the entry and its manifest).
    """
    path = Path(path)
    mpath = manifest_path(path)
    try:
        raw = mpath.read_bytes()
    except FileNotFoundError:
        return "no manifest"
    except OSError as err:
        return f"manifest unreadable: {err.strerror or err}"
    try:
        man = json.loads(raw.decode("utf-8"))
        name, size, digest = man["file"], int(man["bytes"]), str(man["sha256"])
    except (ValueError, UnicodeDecodeError, KeyError, TypeError):
        return f"manifest {mpath.name} is not readable JSON"
    if name != path.name:
        return f"the manifest describes {name!r}"
    if len(data) != size:
        return f"{len(data)} bytes, the manifest records {size}"
    if hashlib.sha256(data).hexdigest() != digest:
        return "content differs from the SHA-256 in the manifest"
    return None


def store_bytes(path: Path, data: bytes) -> Path:
    """Write an entry and then its manifest, each atomically."""
    path = Path(path)
    remove_stale(path.parent)
    fileio.atomic_write(path, data)
    write_manifest(path, data)
    return path


def read_verified(path: Path):
    """``(data, reason)``: the entry's bytes and why they must not be used (``None``: verified).

    ``(None, None)`` if the entry does not exist.
    """
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return None, None
    except OSError as err:
        return None, f"unreadable: {err.strerror or err}"
    return data, check(path, data)


# -- pickled entries ---------------------------------------------------------------------
def entry_path(stem: str, part: str) -> Path:
    return cache_dir() / f"{stem}.{part}.pkl"


def load(stem: str, part: str, validate=None):
    """Unpickle ``<stem>.<part>.pkl`` if it is intact, else ``None``.

    Parameters
    ----------
    stem, part : str
        Entry name (see :func:`cache_key`).
    validate : callable, optional
        ``validate(obj) -> None | str``: a reason if the unpickled object is not
        what this entry must hold (a valid pickle of the wrong object).

    Returns
    -------
    The object, or ``None`` when the entry is missing (silently) or damaged (one
    WARNING log line; the caller rebuilds and :func:`store` overwrites it).
    An intact entry without a manifest (older versions) is adopted: its manifest
    is written once the object passes ``validate``.
    """
    path = entry_path(stem, part)
    data, reason = read_verified(path)
    if data is None and reason is None:
        return None
    legacy = reason == "no manifest"
    if reason is not None and not legacy:
        warn_damaged(path, reason)
        return None
    try:
        obj = pickle.loads(data)
    except Exception as err:  # truncated, garbage, or classes that no longer exist
        warn_damaged(path, f"not a readable pickle: {type(err).__name__}: {err}"[:200])
        return None
    problem = validate(obj) if validate is not None else None
    if problem:
        warn_damaged(path, f"holds the wrong object: {problem}")
        return None
    if legacy:
        try:
            write_manifest(path, data)
            log.debug("pyomo_ancf cache: adopted %s (written without a manifest)", path)
        except OSError:  # read-only cache: use the entry, check it again next time
            pass
    return obj


def store(stem: str, part: str, obj) -> Path:
    """Pickle ``obj`` to ``<stem>.<part>.pkl`` atomically, then its manifest."""
    return store_bytes(entry_path(stem, part), pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


# -- leftovers of killed writers -----------------------------------------------------------
def _writer_pid(name: str):
    """Process id encoded in a temporary name, or ``None`` (names of older versions)."""
    if name.startswith(BUILD_PREFIX):
        field = name[len(BUILD_PREFIX) :].split(".", 1)[0]
    elif name.startswith(".") and name.endswith(".tmp"):
        # .NAME.PID-TOKEN.tmp (see fileio.temporary_name)
        parts = name[:-4].rsplit(".", 1)
        field = parts[-1].split("-", 1)[0] if len(parts) == 2 else ""
    else:
        return None
    return int(field) if field.isdigit() else None


_OLD_TEMPORARY = re.compile(r"^\.[a-z_]+-v\w+-[0-9a-f]{16}\.\w+\.tmp$")


def _is_leftover_name(name: str) -> bool:
    """Only names this package creates: never touch anything else in the directory."""
    if name.startswith(BUILD_PREFIX):
        return True
    if not (name.startswith(".") and name.endswith(".tmp")):
        return False
    return ".pkl." in name or ".so." in name or MANIFEST_SUFFIX + "." in name or bool(_OLD_TEMPORARY.match(name))


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:
        return True
    return True


def remove_stale(directory: Path, now: float | None = None) -> list:
    """Remove temporary files and build folders left behind by killed writers.

    An entry is stale when the process named in it is gone, or when it is older
    than :data:`STALE_SECONDS` (names without a process id).  Returns the removed names.
    """
    directory = Path(directory)
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for entry in entries:
        name = entry.name
        if not _is_leftover_name(name):
            continue
        pid = _writer_pid(name)
        try:
            age = now - entry.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        if pid is not None and pid != os.getpid() and not _alive(pid):
            stale = True
        else:
            stale = age > STALE_SECONDS and pid != os.getpid()
        if not stale:
            continue
        try:
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path, ignore_errors=True)
            else:
                os.unlink(entry.path)
            removed.append(name)
        except OSError:
            pass
    if removed:
        log.info("pyomo_ancf cache: removed leftovers of killed writers in %s: %s", directory, ", ".join(removed))
    return removed

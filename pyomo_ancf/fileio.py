"""Writing files whole or not at all, and JSON that keeps every float.

Everything the package writes to disk (saved solutions, case-study summaries,
the element cache) goes through :func:`atomic_write` or :func:`atomic_output`:
the data goes to a temporary file in the destination folder, is flushed to disk
and then renamed over the destination with :func:`os.replace`, which is atomic
on POSIX.  A reader sees the complete old file or the complete new one, never a
mixture; a process killed half-way leaves the old file untouched and at most a
temporary ``.NAME.PID-TOKEN.tmp`` file (the element cache removes stale ones).

Temporary files are created with mode ``0o666`` filtered by the process umask,
exactly like :func:`open`, so results end up ``0644`` under the usual umask
(:func:`tempfile.mkstemp` would make them ``0600``).

JSON: strict JSON has no NaN or infinity.  :func:`dumps_json` writes a
non-finite float ``x`` as the object ``{"__float__": "nan" | "inf" | "-inf"}``
and :func:`loads_json` turns such objects back into floats, so values round-trip
exactly (finite floats are written with :func:`repr`, which round-trips too).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import secrets
from pathlib import Path

import numpy as np

#: Key of the JSON object that stands for a non-finite float.
FLOAT_TAG = "__float__"
_NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


class FileFormatError(ValueError):
    """A file exists but is not what it should be (truncated, garbage, mismatched); names the file."""


# -- atomic writes ------------------------------------------------------------------
def temporary_name(path: Path, suffix: str = "") -> Path:
    """A fresh temporary file name next to ``path``: ``.NAME.PID-TOKEN.tmp`` + ``suffix``.

    The process id in the name lets a later process tell a temporary file of a
    running writer from one left behind by a killed writer.
    """
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp{suffix}")


def _create(path: Path):
    # O_EXCL: never reuse someone else's temporary file; 0o666 & ~umask like open().
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    return os.open(path, flags, 0o666)


def _fsync_directory(directory: Path):
    # Makes the rename itself durable (power loss); not needed against a killed process.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_temporary(path, data, binary: bool | None = None) -> Path:
    """Write ``data`` to a new temporary file next to ``path`` and flush it to disk.

    Parameters
    ----------
    path : str or Path
        The final destination (only its folder and name are used).
    data : bytes, str or callable
        The content, or ``writer(fh)`` that writes it to an open file.
    binary : bool, optional
        For a callable: open the file in binary mode (default) or text mode (UTF-8).

    Returns
    -------
    Path
        The temporary file; the caller renames it (see :func:`commit`) or removes it.
    """
    path = Path(path)
    tmp = temporary_name(path)
    fd = _create(tmp)
    try:
        if isinstance(data, (bytes, bytearray, memoryview)) or (callable(data) and binary is not False):
            fh = os.fdopen(fd, "wb")
        else:
            fh = os.fdopen(fd, "w", encoding="utf-8")
        with fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        discard(tmp)
        raise
    return tmp


def commit(tmp: Path, path) -> Path:
    """Rename the temporary file ``tmp`` over ``path`` (atomic) and return ``path``."""
    path = Path(path)
    os.replace(tmp, path)
    _fsync_directory(path.parent)
    return path


def discard(p):
    """Remove the file ``p`` if it exists (a temporary file after a failure)."""
    try:
        os.unlink(p)
    except FileNotFoundError:
        pass


def atomic_write(path, data, binary: bool | None = None) -> Path:
    """Write ``path`` whole or not at all (see the module docstring).

    ``data`` is bytes, str (written as UTF-8) or ``writer(fh)``; returns ``path``.
    """
    path = Path(path)
    tmp = write_temporary(path, data, binary)
    try:
        return commit(tmp, path)
    except BaseException:
        discard(tmp)
        raise


def atomic_write_many(items) -> list:
    """Write several files, each whole: all contents first, then the renames in order.

    ``items`` is a sequence of ``(path, data)`` with ``data`` as in
    :func:`atomic_write`.  Nothing is renamed before every content is on disk, so
    an error while writing leaves all destinations untouched, and a killed
    process can only leave a mixture if it dies between two ``os.replace`` calls.
    """
    tmps = []
    try:
        for path, data in items:
            tmps.append((write_temporary(path, data), Path(path)))
        for tmp, path in tmps:
            commit(tmp, path)
    except BaseException:
        for tmp, _ in tmps:
            discard(tmp)
        raise
    return [path for _, path in tmps]


@contextlib.contextmanager
def atomic_output(path):
    """Context manager: yields a temporary path to write (keeping ``path``'s suffix), then renames it.

    For writers that want a file name rather than a file object (``savefig``,
    animation writers)::

        with atomic_output("out/fig.png") as tmp:
            fig.savefig(tmp)
    """
    path = Path(path)
    tmp = temporary_name(path, path.suffix)
    try:
        yield tmp
        commit(tmp, path)
    except BaseException:
        discard(tmp)
        raise


def sha256_file(path, chunk: int = 1 << 20) -> tuple[str, int]:
    """``(hex digest, size in bytes)`` of a file, read in chunks."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while True:
            block = fh.read(chunk)
            if not block:
                break
            h.update(block)
            size += len(block)
    return h.hexdigest(), size


# -- JSON -------------------------------------------------------------------------------
def jsonable(value):
    """``value`` as plain JSON data: numpy scalars and arrays to Python, non-finite floats tagged."""
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isfinite(v):
            return v
        return {FLOAT_TAG: "nan" if v != v else ("inf" if v > 0 else "-inf")}
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def _decode_object(obj: dict):
    if len(obj) == 1 and FLOAT_TAG in obj and obj[FLOAT_TAG] in _NONFINITE:
        return _NONFINITE[obj[FLOAT_TAG]]
    return obj


def dumps_json(data) -> str:
    """Strict JSON text of ``data`` (see the module docstring for non-finite floats)."""
    return json.dumps(jsonable(data), indent=2, sort_keys=True, allow_nan=False) + "\n"


def loads_json(text: str):
    """Parse JSON written by :func:`dumps_json` (tagged non-finite floats become floats again)."""
    return json.loads(text, object_hook=_decode_object)


def write_json(path, data) -> Path:
    """Write ``data`` as JSON to ``path`` atomically (creating the folder); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, dumps_json(data))


def read_json(path, expect=None, what: str = "JSON file"):
    """Read a JSON file, with errors that name the file.

    Parameters
    ----------
    path : str or Path
    expect : type, optional
        Required type of the top-level value (e.g. ``dict``).
    what : str
        What the file should be, for the error messages.

    Raises
    ------
    FileNotFoundError
        if the file does not exist.
    FileFormatError
        if it is not valid UTF-8 JSON (truncated, garbage) or of the wrong type.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        raise FileFormatError(f"{path}: is a directory, expected a {what}") from None
    if not raw.strip():
        raise FileFormatError(f"{path}: is empty ({len(raw)} bytes), expected a {what}")
    try:
        data = loads_json(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise FileFormatError(f"{path}: not a {what} (not UTF-8 text: {err.reason} at byte {err.start})") from None
    except json.JSONDecodeError as err:
        raise FileFormatError(
            f"{path}: not a valid {what} (truncated or damaged?): {err.msg} at line {err.lineno} column {err.colno}"
        ) from None
    if expect is not None and not isinstance(data, expect):
        raise FileFormatError(
            f"{path}: not a {what}: expected a JSON {_json_type(expect)}, got a JSON {_json_type(type(data))}"
        )
    return data


def _json_type(t) -> str:
    return {dict: "object", list: "array", str: "string", int: "number", float: "number", bool: "boolean"}.get(
        t, "null" if t is type(None) else getattr(t, "__name__", str(t))
    )

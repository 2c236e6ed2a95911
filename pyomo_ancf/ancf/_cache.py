"""On-disk cache for derived element code.

Deriving an element with sympy costs seconds to tens of seconds; loading the
generated source costs milliseconds.  Entries are keyed by element type, its
options and :data:`CODE_VERSION`, so changing the derivation invalidates old
entries without manual cleanup.

The directory is ``$PYOMO_ANCF_CACHE`` if set, else ``~/.cache/pyomo_ancf``.
Writes go to a temporary file in the same directory followed by
:func:`os.replace`, which is atomic on POSIX: a concurrent reader (pytest-xdist,
two notebooks) sees either the complete old entry or the complete new one.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from pathlib import Path

#: Bump whenever a derivation or the code generator changes its output.
CODE_VERSION = "4"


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


def load(stem: str, part: str):
    """Unpickle ``<stem>.<part>.pkl`` or return ``None`` if absent or unreadable."""
    path = cache_dir() / f"{stem}.{part}.pkl"
    try:
        with open(path, "rb") as fh:
            return pickle.load(fh)
    except FileNotFoundError:
        return None
    except Exception:
        # A truncated or stale-format entry is treated as a miss and rewritten.
        return None


def store(stem: str, part: str, obj) -> Path:
    """Pickle ``obj`` to ``<stem>.<part>.pkl`` atomically."""
    directory = cache_dir()
    path = directory / f"{stem}.{part}.pkl"
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{stem}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            pickle.dump(obj, fh, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path

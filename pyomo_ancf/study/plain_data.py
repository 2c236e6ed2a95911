"""Plain data: what a study's parameters may be, and the error every study check raises.

Parameters are written into every run's record, hashed into its file name and sent to
the workers, so they are refused here unless they are plain JSON-able values.
"""

from __future__ import annotations

import math

#: The keyword a chain step gets its warm start under.
START = "start"
#: The keyword a run function that takes it gets a folder under, to keep its own finished
#: steps in (a mesh refinement's meshes): a rerun after a crash gets the same folder.
CHECKPOINT = "checkpoint"


class StudyError(ValueError):
    """A study that cannot run as given (bad parameters, folder, scheduler); names the field and value."""


# -- plain data ---------------------------------------------------------------------------
_PLAIN = "str, int, float, bool, None, and lists or str-keyed dicts of them"


def check_plain(value, where: str):
    """Raise :class:`StudyError` unless ``value`` is plain JSON-able data (names ``where`` and the value).

    Parameters are written into every run's record and hashed into its file name, and
    they travel to the workers: a numpy array, an object or a function would do neither
    reliably, so they are refused here rather than halfway through a study.
    """
    if value is None or isinstance(value, (bool, str)):
        return
    if isinstance(value, int):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise StudyError(f"{where} = {value!r}: parameters must be finite numbers")
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            check_plain(v, f"{where}[{i}]")
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise StudyError(f"{where} has the key {k!r} ({type(k).__name__}); dict keys must be str")
            check_plain(v, f"{where}[{k!r}]")
        return
    raise StudyError(
        f"{where} = {short(value)} ({type(value).__module__}.{type(value).__qualname__}) cannot be serialized: "
        f"parameters must be plain data ({_PLAIN}); build objects inside the run function from plain values"
    )


def plain(value):
    """``value`` with tuples as lists (the form it has in JSON and in the hash)."""
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value


def short(value, n=60):
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."

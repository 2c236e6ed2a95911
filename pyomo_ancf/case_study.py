"""Small shared pieces of the case-study scripts: tables, summaries, exit codes."""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from pyomo_ancf.fileio import read_json, write_json


def format_table(rows, columns, headers=None) -> str:
    """A fixed-width text table from a list of dicts."""
    headers = headers or columns
    cells = [[_fmt(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(h), *(len(row[i]) for row in cells)) if cells else len(h) for i, h in enumerate(headers)]
    line = "  ".join(h.rjust(w) for h, w in zip(headers, widths))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells]
    return "\n".join([line, sep, *body])


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        if v != v:
            return "nan"
        return f"{v:.6g}" if abs(v) < 1e5 else f"{v:.4e}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def write_summary(out_dir, summary: dict) -> Path:
    """Write ``out_dir/summary.json`` atomically and return its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return write_json(out / "summary.json", summary)


def read_summary(path) -> dict:
    """A saved ``summary.json`` as a dict.

    Raises
    ------
    FileNotFoundError
        if there is no such file.
    pyomo_ancf.fileio.FileFormatError
        (a ``ValueError``) naming the file when it is truncated, not JSON, or
        not a JSON object as the case studies write.
    """
    return read_json(path, expect=dict, what="case-study summary")


def print_summary(path) -> str:
    """A saved ``summary.json`` as a table (used by ``pyomo-ancf show``)."""
    data = read_summary(path)
    runs = data.get("runs")
    if runs is not None and not (isinstance(runs, list) and all(isinstance(r, dict) for r in runs)):
        runs = None  # not written by a case study: show the scalars only
    lines = []
    scalars = {k: v for k, v in data.items() if not isinstance(v, (dict, list)) or k in ("heights",)}
    width = max((len(k) for k in scalars), default=0)
    for k in sorted(scalars):
        lines.append(f"{k.ljust(width)}  {_fmt(scalars[k])}")
    if runs:
        # 'gradient' and 'start' tell apart rows that share k (adjoint vs FD in the shooting table)
        cols = [c for c in ("case", "k", "gradient", "start", "control", "bounds", "tf", "published_tf",
                            "deviation_percent", "status", "iterations", "function_evaluations", "solve_seconds")
                if any(c in r for r in runs)]
        lines += ["", format_table(runs, cols)]
    if isinstance(data.get("verification"), dict):
        ver = data["verification"]
        lines += ["", "verification:"] + [f"  {k}: {_fmt(v)}" for k, v in ver.items() if k != "reasons"]
        if isinstance(ver.get("reasons"), list):
            lines += ["  reasons:"] + [f"    {r}" for r in ver["reasons"]]
    return "\n".join(lines)


class Stopwatch:
    def __init__(self):
        self.t0 = time.perf_counter()

    def __call__(self) -> float:
        return time.perf_counter() - self.t0


def exit_code(solutions) -> int:
    """0 when every solve reported an optimal point, 1 otherwise."""
    return 0 if all(s.status == "optimal" for s in solutions) else 1


def say(*parts):
    print(*parts, flush=True)
    sys.stdout.flush()


# -- command-line options, checked while parsing (before anything is built) ---------
def int_at_least(lower: int):
    """argparse ``type``: an integer ``>= lower`` (the error names the value)."""

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lower}, got {text!r}") from None
        if value < lower:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lower}, got {text!r}")
        return value

    parse.__name__ = f"integer >= {lower}"
    return parse


def float_in(lower: float = -math.inf, upper: float = math.inf, lower_open: bool = False, upper_open: bool = False):
    """argparse ``type``: a finite float in the given interval (the error names the value)."""
    left = "(" if lower_open or lower == -math.inf else "["
    right = ")" if upper_open or upper == math.inf else "]"
    rng = f"{left}{lower:g}, {upper:g}{right}"

    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number in {rng}, got {text!r}") from None
        ok = math.isfinite(value) and (value > lower if lower_open else value >= lower)
        ok = ok and (value < upper if upper_open else value <= upper)
        if not ok:
            raise argparse.ArgumentTypeError(f"must be a finite number in {rng}, got {text!r}")
        return value

    parse.__name__ = f"number in {rng}"
    return parse


#: A positive finite float (tolerances, forces, time steps).
positive_float = float_in(0.0, lower_open=True)


def output_directory(text) -> Path:
    """argparse ``type`` for ``--out``: a folder that exists or can be created, and is writable.

    Creates the folder and writes (and removes) a probe file, so that a path
    through a regular file, an existing file, or a folder without write
    permission is refused while parsing, not after the solve.
    """
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{str(text)!r} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".pyomo_ancf_write_test.")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise argparse.ArgumentTypeError(f"cannot write into {str(text)!r}: {err.strerror or err}") from None
    return path

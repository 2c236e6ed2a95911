"""Small shared pieces of the case-study scripts: tables, summaries, exit codes."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from pyomo_ancf.solution import write_json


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


def print_summary(path) -> str:
    """A saved ``summary.json`` as a table (used by ``pyomo-ancf show``)."""
    data = json.loads(Path(path).read_text())
    runs = data.get("runs")
    lines = []
    scalars = {k: v for k, v in data.items() if not isinstance(v, (dict, list)) or k in ("heights",)}
    width = max((len(k) for k in scalars), default=0)
    for k in sorted(scalars):
        lines.append(f"{k.ljust(width)}  {_fmt(scalars[k])}")
    if runs:
        cols = [c for c in ("case", "k", "control", "bounds", "tf", "published_tf", "deviation_percent", "status", "iterations", "solve_seconds") if any(c in r for r in runs)]
        lines += ["", format_table(runs, cols)]
    if "verification" in data:
        lines += ["", "verification:"] + [f"  {k}: {_fmt(v)}" for k, v in data["verification"].items()]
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

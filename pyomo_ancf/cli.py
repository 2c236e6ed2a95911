"""Command line: ``pyomo-ancf list | run NAME [options] | show summary.json``."""

from __future__ import annotations

import argparse
import ast
import runpy
import sys
from pathlib import Path

CASE_DIR = Path(__file__).resolve().parents[1] / "case_studies"


def case_studies() -> dict[str, Path]:
    """Case-study scripts of this checkout, by name."""
    if not CASE_DIR.is_dir():
        return {}
    return {p.stem: p for p in sorted(CASE_DIR.glob("*.py")) if not p.name.startswith("_")}


def _first_line(path: Path) -> str:
    try:
        doc = ast.get_docstring(ast.parse(path.read_text()))
    except SyntaxError:
        return ""
    return (doc or "").strip().splitlines()[0] if doc else ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="pyomo-ancf", description="Case studies of pyomo_ancf and saved results.")
    # not required=True: argparse would then report a missing command even for
    # `pyomo-ancf --bogus`, without naming the option it did not understand
    sub = ap.add_subparsers(dest="command", metavar="{list,run,show}")
    sub.add_parser("list", help="list the case studies")
    run = sub.add_parser("run", help="run a case study; options after the name go to it (try --help)")
    run.add_argument("name")
    run.add_argument("options", nargs=argparse.REMAINDER)
    show = sub.add_parser("show", help="print a saved summary.json as a table")
    show.add_argument("path", type=Path)
    args, unknown = ap.parse_known_args(argv)
    if unknown:
        ap.error(f"unrecognized arguments: {' '.join(unknown)}")
    if args.command is None:
        ap.error("a command is needed: list, run NAME or show PATH")

    if args.command == "list":
        cases = case_studies()
        if not cases:
            print(f"no case studies found (looked in {CASE_DIR})")
            return 1
        width = max(map(len, cases))
        for name, path in cases.items():
            print(f"{name.ljust(width)}  {_first_line(path)}")
        return 0
    if args.command == "run":
        cases = case_studies()
        if args.name not in cases:
            print(f"unknown case study {args.name!r}; known: {', '.join(cases) or 'none'}", file=sys.stderr)
            return 2
        sys.argv = [str(cases[args.name]), *args.options]
        try:
            runpy.run_path(str(cases[args.name]), run_name="__main__")
        except SystemExit as stop:
            return int(stop.code or 0) if not isinstance(stop.code, str) else (print(stop.code, file=sys.stderr) or 1)
        return 0
    if args.command == "show":
        from pyomo_ancf.case_study import print_summary
        from pyomo_ancf.fileio import FileFormatError

        path = args.path / "summary.json" if args.path.is_dir() else args.path
        if not path.exists():
            print(f"pyomo-ancf show: no such file: {path}", file=sys.stderr)
            return 2
        try:
            text = print_summary(path)
        except (FileFormatError, OSError) as err:
            print(f"pyomo-ancf show: {err}", file=sys.stderr)
            return 2
        print(text)
        return 0
    return 2


if __name__ == "__main__":
    sys.exit(main())

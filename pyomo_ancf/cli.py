"""Command line: ``pyomo-ancf list | run NAME [options] | show summary.json | study NAME [options]``."""

from __future__ import annotations

import argparse
import ast
import re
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
    sub = ap.add_subparsers(dest="command", metavar="{list,run,show,study}")
    sub.add_parser("list", help="list the case studies")
    run = sub.add_parser("run", help="run a case study; options after the name go to it (try --help)")
    run.add_argument("name")
    run.add_argument("options", nargs=argparse.REMAINDER)
    show = sub.add_parser("show", help="print a saved summary.json as a table")
    show.add_argument("path", type=Path)
    st = sub.add_parser(
        "study", help="run a study (many solves) on Dask: a shipped one by name, or yours as path/to/module.py:name",
        description="Run a study on an embedded Dask LocalCluster (default: one worker per core) or on an existing "
                    "scheduler; finished runs are kept in --out and skipped on a rerun.")
    st.add_argument("name", nargs="?", help="a shipped study (see --list) or MODULE.py:NAME / package.module:NAME")
    st.add_argument("--list", action="store_true", help="list the shipped studies")
    st.add_argument("--module", metavar="PATH",
                    help="a Python file or module defining the study NAME (a Study, or a function returning one)")
    st.add_argument("--workers", type=_workers, default=None,
                    help="worker processes of the embedded cluster (default: the machine's cores; 0: serial, no Dask)")
    st.add_argument("--scheduler", metavar="ADDR", default=None,
                    help="an existing Dask scheduler, e.g. tcp://host:8786 (default: $PYOMO_ANCF_SCHEDULER)")
    st.add_argument("--out", type=Path, default=None, help="the study folder (default results/study_NAME)")
    st.add_argument("--quick", action="store_true", help="the small variant of a shipped study")
    st.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the scheduler (default 10)")
    st.add_argument("--report", action="store_true",
                    help="only print the table of what the folder holds now (nothing runs)")
    st.add_argument("--redo", nargs="*", default=None, metavar="STATUS",
                    help="also rerun the runs with these statuses (always: error, lost), e.g. max_iterations")
    args, unknown = ap.parse_known_args(argv)
    if unknown:
        ap.error(f"unrecognized arguments: {' '.join(unknown)}")
    if args.command is None:
        ap.error("a command is needed: list, run NAME or show PATH (or study NAME)")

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
    if args.command == "study":
        return _study(args, st)
    if args.command == "show":
        from pyomo_ancf.case_study import print_summary
        from pyomo_ancf.fileio import FileFormatError

        path = args.path / "summary.json" if args.path.is_dir() else args.path
        if not path.exists():
            print(f"pyomo-ancf show: no such file: {path}", file=sys.stderr)
            return 2
        try:
            from pyomo_ancf.fileio import read_json

            data = read_json(path, expect=dict, what="case-study summary")
            if isinstance(data.get("study"), dict) and isinstance(data.get("runs"), list):
                from pyomo_ancf.study.report import summary_text

                print(summary_text(data))  # a study folder's summary
                return 0
            text = print_summary(path)
        except (FileFormatError, OSError) as err:
            print(f"pyomo-ancf show: {err}", file=sys.stderr)
            return 2
        print(text)
        return 0
    return 2


def _workers(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0 (0: serial), got {text!r}")
    return value


def _study(args, parser) -> int:
    """``pyomo-ancf study``: list, resolve and run a study; 0 when every run ended optimal."""
    from pyomo_ancf.study.plain_data import StudyError
    from pyomo_ancf.study.shipped import SHIPPED

    if args.list:
        width = max(map(len, SHIPPED))
        for name, build in SHIPPED.items():
            doc = (build.__doc__ or "").strip().splitlines()[0]
            print(f"{name.ljust(width)}  {doc}")
        return 0
    if not args.name:
        parser.error("a study name is needed (see --list), or MODULE.py:NAME for your own")
    try:
        study = _resolve_study(args.name, args.module, args.quick)
        out = args.out or Path("results") / f"study_{study.name}"
        from pyomo_ancf.study.runner import report_study, run_study
        from pyomo_ancf.study.store import FAILED

        if args.report:
            report_study(study, out)
            return 0
        results = run_study(study, out, workers=args.workers, scheduler=args.scheduler, timeout=args.timeout,
                            redo=tuple(FAILED) + tuple(args.redo or ()))
    except StudyError as err:
        print(f"pyomo-ancf study: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0 if results.all_optimal else 1


def _resolve_study(name: str, module: str | None, quick: bool):
    """A Study from a shipped name, ``file.py:NAME``, ``package.module:NAME`` or ``--module PATH`` + NAME."""
    import importlib
    import importlib.util
    import inspect

    from pyomo_ancf.study.api import Study
    from pyomo_ancf.study.plain_data import StudyError
    from pyomo_ancf.study.shipped import SHIPPED, shipped

    if module is None and ":" not in name:
        if name in SHIPPED:
            return shipped(name, quick)
        raise StudyError(f"unknown study {name!r}; the studies that ship: {', '.join(SHIPPED)} "
                         "(your own: path/to/module.py:NAME or --module PATH NAME)")
    where, attr = (module, name) if module is not None else name.rsplit(":", 1)
    if not attr:
        raise StudyError(f"{name!r}: the name of the study after ':' is missing")
    if where.endswith(".py") or "/" in where or Path(where).exists():
        path = Path(where)
        if not path.is_file():
            raise StudyError(f"study module {where!r}: no such file")
        # a stable module name (the study folder records the run function's module), and
        # by-value pickling so that workers without this file on their path can run it
        modname = f"pyomo_ancf_user_{re.sub(r'[^0-9A-Za-z_]', '_', path.resolve().stem)}"
        spec = importlib.util.spec_from_file_location(modname, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[modname] = mod
        sys.path.insert(0, str(path.resolve().parent))
        try:
            spec.loader.exec_module(mod)
        except Exception as err:
            raise StudyError(f"study module {where!r} failed to import: {type(err).__name__}: {err}") from None
        try:
            import cloudpickle

            cloudpickle.register_pickle_by_value(mod)
        except ImportError:
            pass
    else:
        try:
            mod = importlib.import_module(where)
        except ImportError as err:
            raise StudyError(f"study module {where!r} cannot be imported: {err}") from None
    if not hasattr(mod, attr):
        found = [k for k, v in vars(mod).items() if isinstance(v, Study)]
        raise StudyError(f"study module {where!r} has no {attr!r}" + (f"; its studies: {found}" if found else ""))
    obj = getattr(mod, attr)
    if callable(obj) and not isinstance(obj, Study):
        takes_quick = "quick" in inspect.signature(obj).parameters
        obj = obj(quick=quick) if takes_quick else obj()
    if not isinstance(obj, Study):
        raise StudyError(f"{where}:{attr} is {type(obj).__name__}, expected a Study or a function returning one")
    return obj


if __name__ == "__main__":
    sys.exit(main())

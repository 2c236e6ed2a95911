"""Results a person reads: the table of every run, CSV and summary, local optima of a multistart, figures.

:func:`write_report` is called at the end of every study run; it prints the table
(parameters, status, objective, tf, iterations, wall time) and writes into the study
folder ``results.csv`` and ``summary.json``; for a study of kind ``'multistart'`` also
the distinct local optima (:func:`cluster_optima`) as ``optima.csv`` and a figure
``optima.png`` (objective per start; controls of the best optima overlaid).  Every file
is written atomically (:mod:`pyomo_ancf.fileio`).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field

from pyomo_ancf import fileio
from pyomo_ancf.case_study import format_table

#: Columns of every table, after the parameters.
COLUMNS = ("status", "objective", "tf", "iterations", "wall_seconds")


def _scalar(v):
    return v is None or isinstance(v, (bool, int, float, str))


def parameter_names(records) -> list:
    names = []
    for r in records:
        for k in r["parameters"]:
            if k not in names:
                names.append(k)
    return names


def rows(results, extra=()) -> list:
    """One flat dict per run: parameters, the :data:`COLUMNS`, chosen extras, first line of the error."""
    out = []
    for i, r in enumerate(results.records):
        row = {"run": i + 1}
        for k, v in r["parameters"].items():
            row[k] = v if _scalar(v) else fileio.dumps_json(v).replace("\n", "").replace("  ", "")
        for c in COLUMNS:
            row[c] = r.get(c)
        for c in extra:
            v = r.get("record", {}).get(c)
            row[c] = v if _scalar(v) else str(v)
        if r.get("error"):
            row["error"] = r["error"].splitlines()[0][:200]
        out.append(row)
    return out


def table_text(results, extra=None) -> str:
    """The printed table of a study (the CSV has every column; this one fits a terminal)."""
    extra = list(results.study.columns if extra is None else extra)
    rs = rows(results, extra)
    cols = ["run", *parameter_names(results.records), *COLUMNS, *extra]
    heads = [{"wall_seconds": "wall [s]", "tf": "tf [s]", "iterations": "iter"}.get(c, c) for c in cols]
    text = format_table(rs, cols, heads)
    errors = [f"  run {r['run']}: {r['error']}" for r in rs if r.get("error")]
    return text + ("\n\nerrors:\n" + "\n".join(errors) if errors else "")


def csv_text(results) -> str:
    """Every run as CSV: parameters, status, objective, tf, iterations, wall time, the extras, the error."""
    extras = []
    for r in results.records:
        for k, v in r.get("record", {}).items():
            if k not in extras and _scalar(v):
                extras.append(k)
    rs = rows(results, extras)
    cols = ["run", *parameter_names(results.records), *COLUMNS, "solve_seconds", "cpu_seconds", *extras, "error", "key"]
    for row, r in zip(rs, results.records):
        row["solve_seconds"], row["cpu_seconds"], row["key"] = (
            r.get("solve_seconds"),
            r.get("cpu_seconds"),
            r.get("key"),
        )
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in rs:
        w.writerow({c: ("" if row.get(c) is None else (repr(row[c]) if isinstance(row[c], float) else row[c]))
                    for c in cols})
    return buf.getvalue()


# -- local optima --------------------------------------------------------------------------
@dataclass
class Optimum:
    """A distinct local optimum of a multistart: the best run of a cluster and who reached it."""

    objective: float
    tf: float
    runs: list = field(default_factory=list)  # indices into results.records
    best: int = -1
    labels: dict = field(default_factory=dict)  # e.g. {"branch": "elbow-right"}, the members' common values

    @property
    def count(self) -> int:
        return len(self.runs)

    def as_dict(self) -> dict:
        return {"objective": self.objective, "tf": self.tf, "count": self.count,
                "runs": [i + 1 for i in self.runs], "best_run": self.best + 1, **self.labels}


def _close(a, b, rtol):
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= rtol * max(1.0, abs(a), abs(b))


def cluster_optima(records, rtol: float = 1e-3, labels=("branch",)) -> list:
    """Group the optimal runs whose objective and tf agree to ``rtol`` (relative); best first.

    Runs are taken in order of objective and each joins the first optimum it agrees
    with, so the threshold is applied to the optimum's best run, not chained from run to
    run.  Non-optimal runs belong to no optimum.

    Returns
    -------
    list of Optimum
    """
    ok = [(i, r) for i, r in enumerate(records) if r["status"] == "optimal" and r.get("objective") is not None
          and math.isfinite(r["objective"])]
    ok.sort(key=lambda ir: (ir[1]["objective"], ir[1].get("tf") or 0.0))
    out = []
    for i, r in ok:
        for opt in out:
            if _close(opt.objective, r["objective"], rtol) and _close(opt.tf, r.get("tf"), rtol):
                opt.runs.append(i)
                break
        else:
            out.append(Optimum(objective=r["objective"], tf=r.get("tf"), runs=[i], best=i))
    for opt in out:
        for name in labels:
            vals = {str(records[i].get("record", {}).get(name)) for i in opt.runs
                    if records[i].get("record", {}).get(name) is not None}
            if vals:
                opt.labels[name] = "/".join(sorted(vals))
    return out


def optima_text(optima, n_starts: int) -> str:
    rs = [
        {"optimum": k + 1, **o.as_dict(), "runs": ", ".join(map(str, o.as_dict()["runs"]))}
        for k, o in enumerate(optima)
    ]
    cols = ["optimum", "objective", "tf", "count", *sorted({k for o in optima for k in o.labels}), "best_run", "runs"]
    reached = sum(o.count for o in optima)
    return (f"{len(optima)} distinct local optim{'um' if len(optima) == 1 else 'a'} "
            f"({reached} of {n_starts} starts optimal)\n" + format_table(rs, cols))


def plot_optima(results, optima, path, best: int = 4):
    """Objective per start (coloured by optimum) and the controls of the best ``best`` optima overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = results.records
    which = {i: k for k, o in enumerate(optima) for i in o.runs}
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    # the axis spans the optima; a non-optimal start far off is drawn at the edge (as a
    # triangle pointing where it lies), so that it does not squash the optima into a line
    lo = hi = None
    if optima:
        lo, hi = min(o.objective for o in optima), max(o.objective for o in optima)
        pad = 0.25 * (hi - lo) + 0.05 * max(abs(hi), 1e-12)
        lo, hi = lo - pad, hi + pad
    for i, r in enumerate(recs):
        y = r.get("objective")
        if i in which:
            ax[0].plot(i + 1, y, "o", color=f"C{which[i] % 10}")
        elif y is not None and math.isfinite(y):
            if lo is not None and y > hi:
                ax[0].plot(i + 1, hi, "^", color="0.5")
            elif lo is not None and y < lo:
                ax[0].plot(i + 1, lo, "v", color="0.5")
            else:
                ax[0].plot(i + 1, y, "x", color="0.5")
    if lo is not None:
        ax[0].set_ylim(lo, hi)
    for k, o in enumerate(optima[:10]):
        ax[0].axhline(o.objective, color=f"C{k}", lw=0.6, ls=":",
                      label=f"optimum {k + 1}: {o.objective:.5g}" + (f", tf = {o.tf:.4f} s" if o.tf is not None else "")
                      + f" ({o.count}x)")
    failed = [i + 1 for i, r in enumerate(recs) if r["status"] != "optimal"]
    ax[0].set_title(f"objective per start ({len(failed)} not optimal" + (": x, off the axis ^ v" if failed else "")
                    + ")")
    ax[0].set_xlabel("start")
    ax[0].set_ylabel("objective")
    if optima:
        ax[0].legend(fontsize=7)
    styles = ["-", "--", ":", "-."]
    for k, o in enumerate(optima[:best]):
        sol = results.solution(o.best)
        if sol is None:
            continue
        names = sol.control_names or [f"u{j + 1}" for j in range(sol.controls.shape[1])]
        for j in range(sol.controls.shape[1]):
            ax[1].plot(sol.t, sol.controls[:, j], styles[j % 4], color=f"C{k}",
                       label=f"optimum {k + 1} ({o.objective:.5g}): {names[j]}")
    ax[1].set_xlabel("t [s]")
    ax[1].set_ylabel("controls")
    ax[1].set_title(f"controls of the best {min(best, len(optima))} optima")
    if optima:
        ax[1].legend(fontsize=7)
    fig.suptitle(f"study {results.study.name}")
    fig.tight_layout()
    with fileio.atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def summary(results, optima=None) -> dict:
    """Plain data of a study's results (written as ``summary.json``)."""
    keep = ("parameters", "status", "message", "error", "objective", "tf", "iterations", "solve_seconds",
            "wall_seconds", "cpu_seconds", "record", "key", "solution_file")
    out = {
        "study": results.study.identity(),
        "description": results.study.description,
        "kind": results.study.kind,
        "counts": results.counts,
        "runs": [{k: r.get(k) for k in keep} for r in results.records],
        "ran_now": results.ran,
        "reused": results.reused,
        "wall_seconds": results.wall_seconds,
    }
    if optima is not None:
        out["optima"] = [o.as_dict() for o in optima]
    return out


def summary_text(data: dict) -> str:
    """A saved study ``summary.json`` (as a dict) as the printed table (used by ``pyomo-ancf show``)."""
    runs = [r for r in data.get("runs", []) if isinstance(r, dict)]
    names = parameter_names([{"parameters": r.get("parameters") or {}} for r in runs])
    rs = []
    for i, r in enumerate(runs):
        row = {"run": i + 1, **{k: v for k, v in (r.get("parameters") or {}).items() if _scalar(v)}}
        row.update({c: r.get(c) for c in COLUMNS})
        rs.append(row)
    ident = data.get("study", {})
    text = f"study {ident.get('name')!r} (version {ident.get('version')!r}): {data.get('counts')}\n"
    text += format_table(rs, ["run", *names, *COLUMNS])
    if data.get("optima"):
        text += "\n\nlocal optima:\n" + format_table(data["optima"], ["objective", "tf", "count", "best_run"])
    return text


def write_report(results, stream=None) -> dict:
    """Print the table (to ``stream``, if given) and write the report files; returns their paths."""
    folder = results.folder
    files = {"csv": fileio.atomic_write(folder / "results.csv", csv_text(results))}
    optima = None
    text = table_text(results)
    if results.study.kind == "multistart":
        optima = cluster_optima(results.records, results.study.cluster_rtol)
        text += "\n\n" + optima_text(optima, len(results.records))
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["optimum", "objective", "tf", "count", "best_run", "runs", "labels"])
        for k, o in enumerate(optima):
            w.writerow([k + 1, repr(o.objective), "" if o.tf is None else repr(o.tf), o.count, o.best + 1,
                        " ".join(str(i + 1) for i in o.runs), fileio.dumps_json(o.labels).replace("\n", "")])
        files["optima_csv"] = fileio.atomic_write(folder / "optima.csv", buf.getvalue())
        try:
            files["figure"] = plot_optima(results, optima, folder / "optima.png")
        except Exception as err:  # a figure must not cost the results
            text += f"\n(optima.png not written: {type(err).__name__}: {err})"
    data = summary(results, optima)
    data["files"] = {k: str(v) for k, v in files.items()}
    files["summary"] = fileio.write_json(folder / "summary.json", data)
    if stream is not None:
        print("", file=stream)
        print(text, file=stream)
        print(f"\n{results.study.name}: {results.counts}; wrote {files['csv']} and {files['summary']}"
              + (f" and {files.get('figure')}" if files.get("figure") else ""), file=stream, flush=True)
    results.optima = optima
    return files

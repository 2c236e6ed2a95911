"""What a study folder holds, in the order of the study's parameter sets: :class:`StudyResults`, :func:`collect`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pyomo_ancf.study.api import Study
from pyomo_ancf.study.plain_data import plain
from pyomo_ancf.study.store import FAILED, StudyStore, unit_keys


@dataclass
class StudyResults:
    """The records of every run of a study (in the order of its parameter sets) and its folder."""

    study: Study
    folder: Path
    records: list
    units: list = field(default_factory=list)
    wall_seconds: float = 0.0
    ran: int = 0
    reused: int = 0
    optima: list = None  # the distinct local optima of a multistart (set by the report)

    def solution(self, record):
        """The saved Solution of a record (or of the record at an index), or None."""
        if isinstance(record, int):
            record = self.records[record]
        if not record.get("solution_file"):
            return None
        return StudyStore(self.folder, self.study.identity()).load_solution(record)

    def by(self, **params) -> dict:
        """The one record whose parameters include ``params``."""
        hits = [r for r in self.records if all(r["parameters"].get(k) == v for k, v in params.items())]
        if len(hits) != 1:
            raise KeyError(f"{len(hits)} runs of {self.study.name!r} have parameters {params}")
        return hits[0]

    @property
    def counts(self) -> dict:
        out = {}
        for r in self.records:
            out[r["status"]] = out.get(r["status"], 0) + 1
        return out

    @property
    def failed(self) -> list:
        return [r for r in self.records if r["status"] in FAILED or r["status"] == "not run"]

    @property
    def all_optimal(self) -> bool:
        return all(r["status"] in ("optimal", "skipped") for r in self.records)



def collect(study: Study, units, store: StudyStore) -> StudyResults:
    """The records of a study's folder in the order of its parameter sets (``'not run'`` where missing)."""
    records = []
    for u, unit in enumerate(units):
        for s, (params, key) in enumerate(zip(unit, unit_keys(unit))):
            rec = store.load_record(key)
            if rec is None:
                rec = {"study": study.name, "parameters": plain(params), "status": "not run", "message": "",
                       "error": None, "objective": None, "tf": None, "iterations": None, "solve_seconds": None,
                       "wall_seconds": None, "record": {}, "key": key, "solution_file": None}
            rec["parameters"] = plain(params)  # the study's order (the file has its keys sorted)
            rec["unit"], rec["step"] = u, s
            records.append(rec)
    return StudyResults(study=study, folder=store.root, records=records, units=units)

"""The study folder: one record per run, written whole or not at all, keyed by readable name + hash.

Layout::

    DIR/study.json                          name, version and run function of the study (checked on reruns)
    DIR/runs/NAME-HASH.json                 the run's record: parameters, status, error, numbers, files
    DIR/runs/NAME-HASH_solution.json/.npz   its Solution, when it returned one
    DIR/runs/NAME-HASH_carry.json/.npz      what a chain's next step starts from, when not the Solution

``NAME`` is the parameters written out (``k=10_method=collocation``, ``3.5`` as ``3p5``,
shortened when long), ``HASH`` the first 12 hex digits of the SHA-256 of the parameters as canonical
JSON -- for a chain step, of the parameters of every step up to it, because a warm-
started result depends on the path that led to it.

A record is written last, after the Solution files it names, with
:func:`pyomo_ancf.fileio.write_json` (temporary file + rename): a record on disk means
the run is complete, a killed process leaves no record (and at most a temporary file).
A record whose Solution files are missing or do not match is treated as missing.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

from pyomo_ancf import fileio
from pyomo_ancf.study.plain_data import StudyError, plain

#: Statuses that mean "the run did not finish"; a rerun repeats these runs.
FAILED = ("error", "lost")
#: Layout version of the study folder.
FORMAT = 1


def canonical(params) -> str:
    return json.dumps(plain(params), sort_keys=True, separators=(",", ":"), allow_nan=False)


def param_hash(path_params) -> str:
    """12 hex digits of the SHA-256 of a list of parameter dicts (a run, or a chain up to a step)."""
    return hashlib.sha256(canonical(path_params).encode()).hexdigest()[:12]


def readable(params: dict, limit: int = 60) -> str:
    """``k=10_method=collocation``: the parameters as a file-name-safe string."""
    parts = []
    for k, v in params.items():
        if isinstance(v, float):
            text = f"{v:.6g}"  # the name is for reading; the hash has every digit
        else:
            text = v if isinstance(v, str) else json.dumps(plain(v), separators=(",", ""))
        parts.append(f"{k}={text}")
    # no dots: Solution.save would read everything after one as a suffix ("3.5" -> "3p5")
    name = re.sub(r"[^A-Za-z0-9=,+\-]+", "_", "_".join(parts).replace(".", "p")).strip("_") or "run"
    return name if len(name) <= limit else name[: limit - 1].rstrip("_") + "~"


def unit_keys(unit: list) -> list:
    """The file keys of the runs of one unit (a single run, or the steps of a chain)."""
    return [f"{readable(p)}-{param_hash(unit[: i + 1])}" for i, p in enumerate(unit)]


class StudyStore:
    """The folder of one study (see the module docstring)."""

    def __init__(self, root, identity: dict):
        self.root = Path(root)
        self.identity = dict(identity)
        self.runs = self.root / "runs"

    # -- the folder's identity ------------------------------------------------------------------
    def check(self):
        """Refuse a folder that holds something else; raise :class:`StudyError` naming it.

        Checked before anything runs: the folder must be a folder (or not exist), writable,
        and if it has a ``study.json``, of the same study name and version.
        """
        root = self.root
        if root.exists() and not root.is_dir():
            raise StudyError(f"study folder {str(root)!r} exists and is not a folder")
        manifest = root / "study.json"
        if manifest.exists():
            try:
                have = fileio.read_json(manifest, expect=dict, what="study manifest")
            except fileio.FileFormatError as err:
                raise StudyError(f"study folder {str(root)!r}: {err}") from None
            for fieldname in ("name", "version"):
                if have.get(fieldname) != self.identity[fieldname]:
                    raise StudyError(
                        f"study folder {str(root)!r} holds the results of study {have.get('name')!r} "
                        f"(version {have.get('version')!r}), not of {self.identity['name']!r} "
                        f"(version {self.identity['version']!r}): its {fieldname} differs; choose another --out"
                    )
        elif root.is_dir() and (root / "runs").is_dir() and any((root / "runs").glob("*.json")):
            raise StudyError(f"study folder {str(root)!r} has run records but no study.json; choose another --out")
        try:
            self.runs.mkdir(parents=True, exist_ok=True)
            probe = fileio.atomic_write(self.runs / ".write-test", b"")
            probe.unlink()
        except OSError as err:
            raise StudyError(f"study folder {str(root)!r} is not writable: {err.strerror or err}") from None
        if not manifest.exists():
            fileio.write_json(manifest, {**self.identity, "format": FORMAT})

    # -- runs -------------------------------------------------------------------------------
    def record_path(self, key: str) -> Path:
        return self.runs / f"{key}.json"

    def load_record(self, key: str):
        """The record of a run, or None when there is none (or it is damaged or its files do not match)."""
        path = self.record_path(key)
        if not path.exists():
            return None
        try:
            rec = fileio.read_json(path, expect=dict, what="study run record")
        except (fileio.FileFormatError, OSError):
            return None
        for what in ("solution", "carry"):
            name = rec.get(f"{what}_file")
            if name and not (self.runs / f"{name}.json").exists():
                return None
        return rec

    def complete(self, key: str, redo=FAILED):
        """The record if the run is complete (status not in ``redo``), else None."""
        rec = self.load_record(key)
        if rec is None or rec.get("status") in redo or rec.get("status") == "skipped":
            return None
        return rec

    def load_solution(self, rec: dict, what: str = "solution"):
        """The Solution saved with a record (``what='carry'``: the chain carry), or None."""
        from pyomo_ancf.solution import Solution

        name = rec.get(f"{what}_file")
        if not name:
            return None if what == "solution" else self.load_solution(rec, "solution")
        return Solution.load(self.runs / name)

    def checkpoint_path(self, key: str) -> Path:
        """The folder a run keeps its own finished steps in (``Study`` runs taking ``checkpoint``)."""
        return self.runs / f"{key}_steps"

    def discard_checkpoint(self, key: str):
        import shutil

        shutil.rmtree(self.checkpoint_path(key), ignore_errors=True)

    # -- which runs are in flight: a marker file, written before a run starts ------------------
    def running_path(self, key: str) -> Path:
        return self.runs / f".{key}.running"

    def mark_running(self, key: str, what: str = ""):
        """Note on disk that the run ``key`` starts now (a worker that dies leaves the note behind).

        Written plainly, without fsync: the note only has to outlive the process, and its
        content is informative (its existence is what counts).
        """
        self.running_path(key).write_text(what, encoding="utf-8")

    def clear_running(self, key: str):
        fileio.discard(self.running_path(key))

    def is_running(self, key: str) -> bool:
        return self.running_path(key).exists()

    def write(self, key: str, record: dict, solution=None, carry=None) -> dict:
        """Save the Solution (and carry), then the record naming them, each file atomically."""
        self.runs.mkdir(parents=True, exist_ok=True)
        record = dict(record)
        record["solution_file"] = record["carry_file"] = None
        if solution is not None:
            solution.save(self.runs / f"{key}_solution")
            record["solution_file"] = f"{key}_solution"
        if carry is not None and carry is not solution:
            carry.save(self.runs / f"{key}_carry")
            record["carry_file"] = f"{key}_carry"
        record["key"] = key
        fileio.write_json(self.record_path(key), record)
        self.clear_running(key)
        return record

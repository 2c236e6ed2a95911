"""Saved results are one unit, keep every number, and damaged files are refused by name."""

from __future__ import annotations

import json
import math
import os
import warnings

import numpy as np
import pytest

from pyomo_ancf import Solution, fileio
from pyomo_ancf.case_study import print_summary, write_summary
from pyomo_ancf.solution import SolutionFileError


def solution(n=7, seed=1, **kw):
    rng = np.random.default_rng(seed)
    base = dict(
        tau=np.linspace(0, 1, n),
        states=rng.normal(size=(n, 2)),
        controls=rng.normal(size=(n, 1)),
        tf=1.5,
        objective=1.5,
        status="optimal",
        iterations=15,
        state_names=["x", "v"],
        control_names=["u"],
    )
    base.update(kw)
    return Solution(**base)


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_non_finite_numbers_round_trip_exactly(tmp_path):
    info = {"a": -math.inf, "b": [math.nan, 1.0, 0.1], "nested": {"c": math.inf}, "n": np.int64(3)}
    sol = solution(tf=math.nan, objective=math.inf, info=info, solve_seconds=0.1 + 0.2)
    sol.save(tmp_path / "s")
    # strict JSON: no NaN/Infinity tokens that other readers reject
    json.loads((tmp_path / "s.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-standard {c}"))
    back = Solution.load(tmp_path / "s.json")
    assert math.isnan(back.tf) and back.objective == math.inf
    assert back.info["a"] == -math.inf and back.info["nested"]["c"] == math.inf and back.info["n"] == 3
    assert math.isnan(back.info["b"][0]) and back.info["b"][1:] == [1.0, 0.1]
    assert back.solve_seconds == 0.1 + 0.2  # finite floats exactly, too
    np.testing.assert_array_equal(back.states, sol.states)


def test_files_get_the_usual_mode_and_respect_the_umask(tmp_path, umask_022):
    sol = solution()
    sol.save(tmp_path / "s")
    write_summary(tmp_path, {"tf": 1.0})
    for name in ("s.json", "s.npz", "summary.json"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644, name
    os.umask(0o077)
    sol.save(tmp_path / "private")
    assert (tmp_path / "private.json").stat().st_mode & 0o777 == 0o600


def test_the_json_of_one_save_is_refused_with_the_npz_of_another(tmp_path):
    solution(seed=1).save(tmp_path / "a")
    solution(n=9, seed=2).save(tmp_path / "b")
    (tmp_path / "b.npz").replace(tmp_path / "a.npz")
    with pytest.raises(SolutionFileError, match=r"a\.npz does not belong to .*a\.json"):
        Solution.load(tmp_path / "a.json")


def test_a_save_interrupted_between_its_two_files_is_refused(tmp_path, monkeypatch):
    old = solution(n=5, seed=1, iterations=15)
    old.save(tmp_path / "s")
    renames = []
    real = fileio.commit

    def killed_before_the_json(tmp, path):
        if str(path).endswith(".json"):
            raise KeyboardInterrupt  # the process dies after the NPZ was renamed
        renames.append(path)
        return real(tmp, path)

    monkeypatch.setattr(fileio, "commit", killed_before_the_json)
    with pytest.raises(KeyboardInterrupt):
        solution(n=3000, seed=2).save(tmp_path / "s")
    monkeypatch.setattr(fileio, "commit", real)
    assert [p.name for p in renames] == ["s.npz"]
    # old JSON (15 iterations) with the new NPZ (3000 rows): refused, naming the file
    with pytest.raises(SolutionFileError, match=r"s\.npz does not belong to .*s\.json.*interrupted save"):
        Solution.load(tmp_path / "s")
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize(
    "damage, match",
    [
        (
            lambda p: p.write_text(p.read_text()[:40]),
            r"s\.json: not a valid Solution JSON file \(truncated or damaged\?\)",
        ),
        (lambda p: p.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff"), r"s\.json: not a Solution JSON file \(not UTF-8"),
        (
            lambda p: p.write_text("[1, 2, 3]"),
            r"s\.json: not a Solution JSON file: expected a JSON object, got a JSON array",
        ),
        (lambda p: p.write_text(""), r"s\.json: is empty"),
    ],
    ids=["truncated", "garbage", "a list", "empty"],
)
def test_a_damaged_json_is_refused_by_name(tmp_path, damage, match):
    solution().save(tmp_path / "s")
    damage(tmp_path / "s.json")
    with pytest.raises(SolutionFileError, match=match):
        Solution.load(tmp_path / "s")


@pytest.mark.parametrize("cut", [0, 100, -10])
def test_a_truncated_npz_is_refused_by_name(tmp_path, cut):
    solution().save(tmp_path / "s")
    p = tmp_path / "s.npz"
    p.write_bytes(p.read_bytes()[:cut])
    with pytest.raises(SolutionFileError, match=r"s\.npz does not belong to"):
        Solution.load(tmp_path / "s")


def test_files_of_older_versions_load_with_a_warning_and_garbage_npz_is_named(tmp_path):
    solution().save(tmp_path / "s")
    meta = json.loads((tmp_path / "s.json").read_text())
    del meta["arrays_file"], meta["format"]
    meta["tf"] = None  # older versions wrote NaN as null
    (tmp_path / "s.json").write_text(json.dumps(meta))
    with pytest.warns(UserWarning, match="cannot be checked"):
        back = Solution.load(tmp_path / "s")
    assert math.isnan(back.tf)
    (tmp_path / "s.npz").write_bytes(b"PK\x03\x04 not really a zip")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(SolutionFileError, match=r"s\.npz: not a readable NPZ archive"):
            Solution.load(tmp_path / "s")


def test_missing_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nothing\.json"):
        Solution.load(tmp_path / "nothing")
    solution().save(tmp_path / "s")
    (tmp_path / "s.npz").unlink()
    with pytest.raises(FileNotFoundError, match=r"s\.npz: no such file \(the arrays of s\.json\)"):
        Solution.load(tmp_path / "s")


def test_atomic_helpers_leave_nothing_behind_on_failure(tmp_path):
    target = tmp_path / "f.png"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with fileio.atomic_output(target) as tmp:
            assert tmp.suffix == ".png" and tmp.parent == tmp_path
            tmp.write_text("half")
            raise RuntimeError("writer failed")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["f.png"]

    def boom(fh):
        fh.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        fileio.atomic_write_many([(tmp_path / "a.bin", b"complete"), (tmp_path / "b.bin", boom)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png"]  # neither was renamed


def test_summaries_keep_non_finite_numbers_and_show_prints_them(tmp_path):
    path = write_summary(tmp_path, {"tf": math.nan, "objective": math.inf, "runs": [{"case": "a", "tf": -math.inf}]})
    data = fileio.read_json(path)
    assert math.isnan(data["tf"]) and data["objective"] == math.inf and data["runs"][0]["tf"] == -math.inf
    text = print_summary(path)
    assert "nan" in text and "inf" in text

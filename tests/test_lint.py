"""The tree passes ``ruff check`` with the rules of ``pyproject.toml`` ([tool.ruff]).

Without ruff the test skips on a developer's machine; under ``CI=true`` a missing
ruff fails (it is in the ``test`` extra, which ``scripts/install.sh`` installs).
"""

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Paths being rewritten on other branches, left out here (not in the config) until
#: those rewrites are merged and cleaned; remove an entry once its path is clean.
PENDING = ()


def _ruff():
    """The ruff command: the executable next to this Python, on PATH, or the module."""
    here = Path(sys.executable).with_name("ruff")
    if here.exists():
        return [str(here)]
    if shutil.which("ruff"):
        return [shutil.which("ruff")]
    # the wheel ships the binary; `python -m ruff` runs it
    if importlib.util.find_spec("ruff") is None:
        return None
    return [sys.executable, "-m", "ruff"]


def test_ruff_check_is_clean():
    cmd = _ruff()
    if cmd is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI=true but ruff is not installed (it is in the 'test' extra)")
        pytest.skip("ruff is not installed")
    args = cmd + ["check", "--no-cache", "--output-format", "concise"]
    if PENDING:
        args += ["--extend-exclude", ",".join(PENDING)]
    proc = subprocess.run(args + ["."], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"ruff check found problems:\n{proc.stdout}\n{proc.stderr}"

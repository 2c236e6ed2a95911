"""The API reference builds from the docstrings without a warning, and the tutorials' links into it resolve.

``make docs`` runs the same build.  Without Sphinx the test skips on a developer's
machine; under ``CI=true`` a missing Sphinx fails (it is in the ``test`` extra).
"""

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
API = DOCS / "api"
#: A tutorial's link into the built reference: ``api/_build/html/<page>.html#<anchor>``.
LINK = re.compile(r"\]\(api/_build/html/([\w.-]+\.html)(?:#([\w.-]+))?\)")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    if importlib.util.find_spec("sphinx") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI=true but Sphinx is not installed (it is in the 'test' extra)")
        pytest.skip("Sphinx is not installed")
    out = tmp_path_factory.mktemp("api_html")
    # -W: every warning (a docstring docutils cannot parse, an ambiguous reference) is an error
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(API), str(out)],
        capture_output=True, text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"},
    )
    assert proc.returncode == 0, f"sphinx failed:\n{proc.stdout}\n{proc.stderr}"
    assert proc.stderr.strip() == "", proc.stderr
    return out


@pytest.mark.slow
def test_api_reference_builds_without_warnings(built):
    html = (built / "problem.html").read_text()
    # the core classes are there with their numpydoc parameters
    assert 'id="pyomo_ancf.problem.OptimalControlProblem"' in html
    assert 'id="pyomo_ancf.dynamics.SymbolicDynamics"' in html
    ver = (built / "verification.html").read_text()
    assert 'id="pyomo_ancf.verification.verify"' in ver and 'id="pyomo_ancf.verification.Thresholds"' in ver
    assert "Parameters" in ver


@pytest.mark.slow
def test_tutorial_links_into_the_reference_resolve(built):
    links = []
    for page in sorted(DOCS.glob("*.md")):
        links += [(page.name, target, anchor) for target, anchor in LINK.findall(page.read_text())]
    assert len({page for page, _, _ in links}) >= 3, "the tutorials should link into the API reference"
    for page, target, anchor in links:
        path = built / target
        assert path.exists(), f"{page}: link to {target}, which the build does not have"
        if anchor:
            assert f'id="{anchor}"' in path.read_text(), f"{page}: {target}#{anchor} has no such anchor"


def test_api_sources_stay_out_of_the_executed_docs():
    # tests/test_docs.py runs every ```python block of docs/*.md; the reference lives in docs/api/*.rst
    assert not list(API.glob("*.md"))
    for rst in API.glob("*.rst"):
        assert "```python" not in rst.read_text()

"""Every ```python block in docs/ runs, in order, one namespace per page."""

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGES = sorted(DOCS.glob("*.md"))
FENCE = re.compile(r"^```python[^\n]*\n(.*?)^```", re.S | re.M)


def blocks(page: Path):
    return FENCE.findall(page.read_text())


# tens of seconds to minutes each; and the gradient and verifier tutorials (several seconds
# each; the methods they show have their own tests in the fast subset)
SLOW_PAGES = {"flexible_arm.md", "sizing.md", "flexible_scara.md", "gradients.md", "discrete_adjoints.md",
              "verification.md"}


@pytest.mark.parametrize(
    "page", [pytest.param(p, marks=pytest.mark.slow) if p.name in SLOW_PAGES else p for p in PAGES],
    ids=[p.name for p in PAGES],
)
def test_docs_page_runs(page, tmp_path, monkeypatch, require_ipopt):
    code = blocks(page)
    if not code:
        pytest.skip(f"{page.name} has no python blocks")
    monkeypatch.chdir(tmp_path)  # pages write results into the working directory
    namespace = {"__name__": f"docs_{page.stem}"}
    for i, block in enumerate(code):
        try:
            exec(compile(block, f"{page.name}[block {i + 1}]", "exec"), namespace)
        except Exception as err:
            raise AssertionError(f"{page.name}, code block {i + 1} failed: {err!r}\n{block}") from err


def test_there_are_docs_pages():
    assert (DOCS / "getting_started.md").exists()

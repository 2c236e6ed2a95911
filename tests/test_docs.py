"""Every ```python block in docs/ (results pages included) and in the README runs, in order, one namespace per page."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: the tutorials, the results pages under docs/results/, and the README's first script
PAGES = sorted(p for p in DOCS.rglob("*.md") if "api" not in p.relative_to(DOCS).parts) + [ROOT / "README.md"]
FENCE = re.compile(r"^```python[^\n]*\n(.*?)^```", re.S | re.M)


def blocks(page: Path):
    return FENCE.findall(page.read_text())


# tens of seconds to minutes each; and the gradient and verifier tutorials (several seconds
# each; the methods they show have their own tests in the fast subset)
SLOW_PAGES = {"flexible_arm.md", "sizing.md", "flexible_scara.md", "gradients.md", "discrete_adjoints.md",
              "verification.md", "flexible_robot.md"}


#: the pages with code (the results pages and some notes are tables and prose only)
RUNNABLE = [p for p in PAGES if blocks(p)]


@pytest.mark.parametrize(
    "page", [pytest.param(p, marks=pytest.mark.slow) if p.name in SLOW_PAGES else p for p in RUNNABLE],
    ids=[str(p.relative_to(ROOT)) for p in RUNNABLE],
)
def test_docs_page_runs(page, tmp_path, monkeypatch, require_ipopt):
    code = blocks(page)
    monkeypatch.chdir(tmp_path)  # pages write results into the working directory
    namespace = {"__name__": f"docs_{page.stem}"}
    for i, block in enumerate(code):
        try:
            exec(compile(block, f"{page.name}[block {i + 1}]", "exec"), namespace)
        except Exception as err:
            raise AssertionError(f"{page.name}, code block {i + 1} failed: {err!r}\n{block}") from err


def test_there_are_docs_pages():
    assert (DOCS / "getting_started.md").exists()


def test_the_readme_has_a_first_script_and_stays_short():
    readme = (ROOT / "README.md").read_text()
    assert blocks(ROOT / "README.md"), "the README's first script is a ```python block the suite runs"
    assert len(readme.splitlines()) <= 150


def test_no_docs_page_is_over_the_limit():
    long = [f"{p.relative_to(ROOT)}: {n} lines" for p in PAGES if (n := len(p.read_text().splitlines())) > 400]
    assert not long, "docs pages over 400 lines (move measurements to docs/results/):\n" + "\n".join(long)


HISTORY = re.compile(r"\bissues? \d+|\bsessions?\b|\battempts?\b|\b20\d\d-\d\d-\d\d\b", re.I)


def test_docs_speak_of_the_package_not_of_its_history():
    found = [f"{p.relative_to(ROOT)}:{i}: {m.group(0)!r}" for p in PAGES
             for i, line in enumerate(p.read_text().splitlines(), 1) for m in HISTORY.finditer(line)]
    assert not found, "issue numbers, sessions, attempts or dates in the docs:\n" + "\n".join(found)


MD_LINK = re.compile(r"\]\(([^)#\s]+\.md)(?:#[^)]*)?\)")


def test_links_between_pages_resolve():
    broken = [f"{p.relative_to(ROOT)}: {target}" for p in PAGES for target in MD_LINK.findall(p.read_text())
              if not (p.parent / target).resolve().exists()]
    assert not broken, "links to pages that do not exist:\n" + "\n".join(broken)

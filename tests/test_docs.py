"""Every ```python block of docs/*.md runs on its own, from a temporary directory, and the pages
hang together: every relative link of README.md, CHANGELOG.md, benchmarks/RESULTS.md and
docs/*.md names an existing file (and heading), and mkdocs.yml's nav lists exactly docs/*.md.

A block may not rely on the repository root as its working directory (a reader runs it from
anywhere); a block that needs an optional package is skipped when it is missing. The site itself
is not built here (mkdocs is not a test dependency).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", ROOT / "benchmarks" / "RESULTS.md", *DOCS]
NEEDS = {"gymnasium": "gymnasium", "stormpy": "stormpy", "mdptoolbox": "mdptoolbox",
         "matplotlib": "matplotlib"}


def _blocks():
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        for k, code in enumerate(re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)):
            marks = [pytest.mark.slow] if "paper_grid(" in code else []
            yield pytest.param(code, id=f"{path.stem}-{k}", marks=marks)


@pytest.mark.parametrize("code", list(_blocks()))
def test_docs_block_runs_on_its_own(code, tmp_path, monkeypatch):
    for word, module in NEEDS.items():
        if re.search(rf"^\s*(import|from) {word}\b", code, flags=re.M):
            pytest.importorskip(module)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "docs", "exec"), {"__name__": "__docs__"})  # noqa: S102


def _prose(text: str) -> str:
    """``text`` without its fenced code blocks (a link-like string in code is not a link)."""
    return re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)


def _anchors(path: Path) -> set[str]:
    """The heading anchors of a Markdown page, slugged as GitHub does."""
    headings = re.findall(r"^#{1,6} (.+)$", _prose(path.read_text(encoding="utf-8")), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


def _links():
    for page in PAGES:
        for target in re.findall(r"\]\(([^)\s]+)\)", _prose(page.read_text(encoding="utf-8"))):
            if not re.match(r"[a-z]+:", target):
                yield pytest.param(page, target, id=f"{page.name}->{target}")


@pytest.mark.parametrize(("page", "target"), list(_links()))
def test_relative_links_name_existing_files_and_headings(page, target):
    file, _, anchor = target.partition("#")
    dest = (page.parent / file).resolve() if file else page
    assert dest.is_file(), f"{page.relative_to(ROOT)} links to a missing {file}"
    if anchor:
        assert anchor in _anchors(dest), f"{page.relative_to(ROOT)}: no heading #{anchor} in {file}"


def test_the_mkdocs_nav_lists_exactly_the_pages_of_docs():
    config = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    assert re.search(r"^docs_dir: docs$", config, flags=re.M)
    nav = config[config.index("\nnav:\n"):]
    listed = re.findall(r"^  - [^:\n]+: (\S+\.md)$", nav, flags=re.M)
    assert len(listed) == len(set(listed))
    assert sorted(listed) == sorted(p.name for p in DOCS)

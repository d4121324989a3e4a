"""Every ```python block of docs/*.md runs on its own, from a temporary directory, and the pages
hang together: every relative link of README.md, CHANGELOG.md, benchmarks/RESULTS.md and
docs/*.md names an existing file (and heading), mkdocs.yml's nav lists exactly docs/*.md, and
the site builds with ``mkdocs build --strict`` (a warning is an error) into a temporary
directory, its API reference (docs/reference.md) generated from the docstrings of exactly
``survival_em.__all__`` (issue 21, item 5).

A block may not rely on the repository root as its working directory (a reader runs it from
anywhere); a block that needs an optional package is skipped when it is missing, and so is the
build when mkdocs, mkdocs-material or mkdocstrings (the test extras) are.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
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


def test_the_api_reference_documents_exactly_the_public_names():
    import survival_em

    text = (ROOT / "docs" / "reference.md").read_text(encoding="utf-8")
    documented = re.findall(r"^::: survival_em\.(\w+)$", text, flags=re.M)
    assert len(documented) == len(set(documented))
    public = set(survival_em.__all__) - {"__version__"}
    assert not public - set(documented), "add a `::: survival_em.NAME` line to docs/reference.md"
    assert not set(documented) - public, "docs/reference.md documents names outside __all__"


def test_the_site_builds_with_warnings_as_errors(tmp_path):
    for module in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python"):
        pytest.importorskip(module)
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "NO_COLOR": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
         "--site-dir", str(tmp_path / "site")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    log = done.stdout + done.stderr
    assert done.returncode == 0, log
    assert not re.search(r"^(WARNING|ERROR)\b", log, flags=re.M), log
    assert (tmp_path / "site" / "reference" / "index.html").is_file()

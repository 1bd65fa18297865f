"""The user docs: every relative link resolves, and the results page stays a page of results."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    missing = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+://", target) or target.startswith("#"):
            continue
        path = target.split("#")[0]
        if not (page.parent / path).exists():
            missing.append(target)
    assert not missing, f"{page.name}: {missing}"


def test_the_results_page_is_current_results_only():
    text = (ROOT / "docs" / "results.md").read_text()
    assert len(text.splitlines()) <= 250
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text)  # no dated entries
    assert "How the defaults were found" not in text


def test_the_docs_never_point_outside_the_repository():
    for page in PAGES:
        assert "../shared" not in page.read_text() and "DESIGN.md" not in page.read_text(), page.name

"""README and docs/: every relative link resolves inside the repository, no path points outside
it, and the conventions users need are written down (issue 15)."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(#[^)]*)?\)")


def test_links_resolve_inside_the_repository() -> None:
    assert len(DOCS) >= 5
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        assert "../shared" not in text and "/work/" not in text, doc
        for target, _anchor in LINK.findall(text):
            if "://" in target:
                continue
            path = (doc.parent / target).resolve()
            assert path.is_file(), (doc.name, target)
            assert REPO in path.parents, (doc.name, target)


def test_docs_state_the_conventions_and_the_walkthrough() -> None:
    conv = (REPO / "docs" / "conventions.md").read_text(encoding="utf-8")
    for must in ("z up", "root → tip", "leading edge", "counter-clockwise", "nose up", "right side down",
                 "w < 0", "right turn negative", "≥ 10 revolutions"):
        assert must in conv, must
    walk = (REPO / "docs" / "your-own-flight.md").read_text(encoding="utf-8")
    for must in (".venv/bin/activate", "vehicle.toml", "theta0_deg", "at least 10 revolutions",
                 "make -j2 all LOGS=", "BUILD="):
        assert must in walk, must
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    assert "docs/conventions.md" in readme and "docs/your-own-flight.md" in readme

"""The README and the documentation a new user reads: short, links that resolve in the repository,
the test command CI runs, and no talk of how the software was built."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "benchmarks" / "README.md"]


def test_readme_is_a_page_to_start_from():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) < 250
    assert "![" in text.split("## Two commands")[0]  # a picture on the first screen
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert ci in text  # the test command CI runs is the README's


def test_every_link_resolves_inside_the_repository():
    for page in PAGES:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if target.startswith(("http://", "https://")):
                continue
            assert (page.parent / target).exists(), f"{page.relative_to(ROOT)}: {target} does not exist"


def test_the_pages_speak_of_the_software_not_of_how_it_was_built():
    for page in PAGES:
        text = page.read_text().lower()
        for phrase in ("this stage", "last stage", "the issue's", "before this stage", "`notes.md`"):
            assert phrase not in text, f"{page.relative_to(ROOT)} says '{phrase}'"

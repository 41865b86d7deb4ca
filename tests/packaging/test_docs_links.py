"""Every relative link in README.md and docs/**/*.md names a file that exists, and a #anchor names a heading of it.

Links inside fenced code blocks and inline code are not links. Anchors follow GitHub's heading slugs
(lower case, punctuation but `-` and `_` dropped, spaces to `-`, a repeated slug numbered `-1`, `-2`, ...).
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]

FENCE = re.compile(r"^\s*(```|~~~).*?^\s*\1\s*$", re.MULTILINE | re.DOTALL)
INLINE_CODE = re.compile(r"(`+)(?!`).*?(?<!`)\1(?!`)", re.DOTALL)
# [text](target) and ![alt](target); the text may hold one level of brackets (an image inside a link)
LINK = re.compile(r"\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^()\s<>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$", re.MULTILINE)
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)  # https:, mailto:, ...


def prose(text: str) -> str:
    """The page without its code: fenced blocks and inline code spans blanked."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading's text."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link in a heading anchors on its text
    text = text.replace("`", "").strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    found: set[str] = set()
    counts: dict[str, int] = {}
    for match in HEADING.finditer(FENCE.sub("", path.read_text())):
        base = slug(match.group(1))
        n = counts.get(base, 0)
        counts[base] = n + 1
        found.add(base if n == 0 else f"{base}-{n}")
    return found


def links(path: Path) -> list[str]:
    return [m.group(1) for m in LINK.finditer(prose(path.read_text()))]


def broken(path: Path) -> list[str]:
    """Each relative link of `path` that leads nowhere, with why."""
    problems = []
    for target in links(path):
        if EXTERNAL.match(target):
            continue
        file_part, _, anchor = target.partition("#")
        destination = (path.parent / unquote(file_part)).resolve() if file_part else path
        if not destination.exists():
            problems.append(f"{target}: no such file")
        elif anchor and destination.suffix == ".md" and anchor.lower() not in anchors(destination):
            problems.append(f"{target}: no heading #{anchor} in {destination.name}")
    return problems


def test_the_slugs_are_githubs():
    assert slug("Repeated-query scaling (`nwm bench scaling`)") == "repeated-query-scaling-nwm-bench-scaling"
    assert slug("`nwm_sim` and `nwm_follower`") == "nwm_sim-and-nwm_follower"
    assert slug("Does the future depend on the action?") == "does-the-future-depend-on-the-action"


def test_the_checker_finds_a_broken_link(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "there.md").write_text("# A heading\n")
    page.write_text("[ok](there.md) [ok](there.md#a-heading) [gone](missing.md) [no anchor](there.md#nope)\n"
                    "`[code](missing.md)`\n```\n[code](missing.md)\n```\n[web](https://example.com/x)\n")
    assert broken(page) == ["missing.md: no such file", "there.md#nope: no heading #nope in there.md"]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_no_broken_relative_link(page):
    assert broken(page) == []


def test_the_readme_is_a_door():
    """The front page stays short, and every page under docs/ is one click from it."""
    readme = ROOT / "README.md"
    assert len(readme.read_text().splitlines()) <= 260
    linked = {(ROOT / target.partition("#")[0]).resolve() for target in links(readme) if not EXTERNAL.match(target)}
    assert [p.name for p in sorted((ROOT / "docs").glob("*.md")) if p.resolve() not in linked] == []

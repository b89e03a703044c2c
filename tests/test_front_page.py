"""The front page stays a front page, and the manual's links go somewhere.

README.md: at most 250 lines and 20 KB; README.md and the manual (docs/**/*.md): no paths of one
machine, no commit hashes, no history of the project's work (that lives in reports/HISTORY.md), and
every relative link and image resolves to a file, and every ``#anchor`` to a heading of the page it
names (the GitHub slug rule, which the manual's MyST build uses: ``myst_heading_anchors``).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MANUAL = sorted(p for p in (ROOT / "docs").rglob("*.md") if "_build" not in p.parts)
PAGES = [README, *MANUAL]

MAX_LINES = 250
MAX_BYTES = 20 * 1024

_FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.MULTILINE | re.DOTALL)
_INLINE_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t]*#*[ \t]*$", re.MULTILINE)
_SLUG_CLEAN = re.compile(r"[^\w\u4e00-\u9fff\- ]")
#: A path of one machine: where this project's work trees, the root's home and scratch files live.
_MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:work|root|tmp)/")
#: A git commit hash: 7–40 hex digits with at least one letter and one digit, standing alone.
_HASH = re.compile(r"(?<![\w.-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}(?![\w-])")
#: Words that narrate the project's history rather than describe the toolkit.
_HISTORY = re.compile(
    r"\b(?:sessions?|issue \d+|(?:first|second|third|fourth|fifth|sixth|seventh|eighth|ninth) round"
    r"|used to be|until now|so far)\b",
    re.IGNORECASE,
)
#: Before/after figures ("10.91 → 8.63"): a report's business, not the front page's.
_BEFORE_AFTER = re.compile(r"\d\s*(?:→|->)\s*[−-]?\d")


def _prose(text: str) -> str:
    """The text without fenced code blocks and inline code, where paths and hashes are literal."""
    return _INLINE_CODE.sub("", _FENCE.sub("", text))


def _slug(title: str) -> str:
    """GitHub's heading anchor of a Markdown heading's text (as myst_parser.slugs.github_slugify)."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", title)  # a link shows its text
    text = text.replace("`", "").replace("*", "")
    return _SLUG_CLEAN.sub("", text.lower().replace(" ", "-"))


def _anchors(path: Path) -> set[str]:
    return {_slug(title) for title in _HEADING.findall(_FENCE.sub("", path.read_text()))}


def _links(path: Path) -> list[str]:
    return _LINK.findall(_FENCE.sub("", path.read_text()))


def _relative(target: str) -> bool:
    return not re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE)


def _broken(page: Path, target: str) -> str | None:
    """Why ``target`` (a link on ``page``) does not resolve, or None."""
    file_part, _, anchor = target.partition("#")
    linked = (page.parent / file_part).resolve() if file_part else page
    if not linked.exists():
        return f"{page.name}: link to {target!r}: no such file"
    if anchor and linked.suffix == ".md" and anchor not in _anchors(linked):
        return f"{page.name}: link to {target!r}: no heading with the anchor #{anchor}"
    return None


def test_readme_is_a_front_page():
    text = README.read_text()
    assert len(text.splitlines()) <= MAX_LINES, f"README.md has {len(text.splitlines())} lines"
    assert len(text.encode()) <= MAX_BYTES, f"README.md has {len(text.encode())} bytes"


def test_readme_reaches_real_data_and_own_photos_early():
    head = "\n".join(README.read_text().splitlines()[:120]).lower()
    for what in ("behave", "smpl-h", "--chore-checkpoint", "--images"):
        assert what in head, f"README.md's first 120 lines do not mention {what}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_machine_paths_hashes_or_history(page):
    text = _prose(page.read_text())
    for pattern, what in ((_MACHINE_PATH, "a path of one machine"), (_HASH, "a commit hash"),
                          (_HISTORY, "the project's history")):
        found = [m.group(0) for m in pattern.finditer(text)]
        assert not found, f"{page.relative_to(ROOT)} names {what}: {found[:5]}"


def test_readme_quotes_no_before_after_figures():
    found = _BEFORE_AFTER.findall(_prose(README.read_text()))
    assert not found, f"README.md narrates a change of figures: {found[:5]} (put it in reports/HISTORY.md)"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    problems = [_broken(page, t) for t in _links(page) if _relative(t)]
    problems = [p for p in problems if p]
    assert not problems, f"{page.relative_to(ROOT)}:\n" + "\n".join(problems)


def test_the_checks_catch_what_they_are_for(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "other.md").write_text("# Other page\n\n## The `chore-eval score` step\n")
    page.write_text("# Page\n\n[ok](other.md#the-chore-eval-score-step) [bad](other.md#nothing) "
                    "[gone](missing.md) [self](#page) [web](https://example.org/x)\n\n"
                    "```\n[in code](nowhere.md) /work/x cd51530\n```\n")
    links = [t for t in _links(page) if _relative(t)]
    assert links == ["other.md#the-chore-eval-score-step", "other.md#nothing", "missing.md", "#page"]
    assert [bool(_broken(page, t)) for t in links] == [False, True, True, False]
    prose = _prose(page.read_text() + "\nInline `/work/y` and prose /root/z.\n")
    assert _MACHINE_PATH.findall(prose) == ["/root/"]
    assert _HASH.search("fixed in cd51530 today") and not _HASH.search("1008 sequences, 2026")
    assert not _HASH.search("deadbeefcafe") and not _HASH.search("step_0001000.pt")
    assert _HISTORY.search("since the seventh session") and _HISTORY.search("as issue 15 asked")
    assert _BEFORE_AFTER.search("10.91 → 8.63 cm") and not _BEFORE_AFTER.search("x → y")

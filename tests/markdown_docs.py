"""The repository's markdown as the docs tests read it: which files there are, the shell blocks
a doc marks as runnable, the links it makes, its headings' anchors and the paths it names.

The convention (docs/README.md, "Runnable examples"): a fenced ```` ```sh ```` block directly
below a line that holds only ``<!-- runnable -->`` is run by ``tests/e2e/test_docs.py``, in
order with the other runnable blocks of its file, against one lockstep vehicle. The mark is an
HTML comment, so a reader of the rendered page sees the block alone. A mark inside a fenced
block (a doc that shows the convention) is text, not a mark.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
RUNNABLE_MARK = "<!-- runnable -->"
SHELL_FENCE = "```sh"
"""The only opening fence a runnable mark may stand above; the block runs in bash."""
SKIPPED_DIRS = {"build", "dist", "node_modules"}
"""Folders of build output whose markdown is not the project's (hidden ones are skipped too)."""

FENCE = re.compile(r"^ {0,3}(?P<fence>`{3,}|~{3,})(?P<info>.*)$")
LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\((?P<target><[^>]*>|[^)\s]+)(?:\s+\"[^\"]*\")?\)")
INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1")
SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")
HEADING = re.compile(r"^ {0,3}#{1,6}\s+(?P<title>.*?)\s*#*\s*$")
PARENT_PATH = re.compile(r"(?<![.\w])(?:\.\./)+[\w.*/-]*")
"""A relative path up out of its file's folder (``../x``): outside the repository when it
climbs above the root (``docs/`` may link ``../params/PARAMETERS.md``; ``README.md`` may not
name ``../x``). Not ``.../fc/motors``, an ellipsis."""
OUTSIDE_PATHS = (
    (re.compile(r"~/"), "a path in a home directory ('~/')"),
    (
        re.compile(r"(?<![\w.~:/\\\])}>-])/(?=[A-Za-z_.])[\w.-]+(?:/[\w.*-]*)*"),
        "an absolute path",
    ),
)
"""What names a place outside the repository wherever it stands, and how to say so. The
absolute-path pattern skips a slash after a word, a dot, a colon or another slash, so that units
(m/s), ranges (400/1200 Hz), zenoh keys (``.../fc/motors``), endpoints (``tcp/127.0.0.1:7447``)
and URLs pass."""


class DocFormatError(ValueError):
    """A runnable mark that marks no shell block, or a block that never closes."""


@dataclass(frozen=True)
class ShellBlock:
    """One runnable shell block of a doc."""

    path: Path
    """The doc, relative to the repository root."""
    line: int
    """Line (1-based) of the block's first command, the line after its fence."""
    text: str
    """The block's lines, without the fences."""

    @property
    def where(self) -> str:
        """``docs/page.md:LINE``, the block's first line."""
        return f"{self.path}:{self.line}"


@dataclass(frozen=True)
class Link:
    """A markdown link or image of a doc, outside code."""

    path: Path
    line: int
    target: str


def markdown_files() -> list[Path]:
    """Every markdown file of the repository (relative paths), outside hidden folders (.git,
    .venv, caches) and build output."""
    found = []
    for path in REPO_ROOT.rglob("*.md"):
        relative = path.relative_to(REPO_ROOT)
        folders = relative.parts[:-1]
        if any(part.startswith(".") or part in SKIPPED_DIRS for part in folders):
            continue
        if any(part.endswith(".egg-info") for part in folders):
            continue
        if folders[:1] == ("logs",) and len(folders) > 1:
            continue  # runtime output (git-ignored); logs/README.md itself is the project's
        found.append(relative)
    return sorted(found)


def doc_files() -> list[Path]:
    """The docs whose runnable blocks are run: README.md, then docs/ in name order."""
    docs = sorted(p.relative_to(REPO_ROOT) for p in (REPO_ROOT / "docs").rglob("*.md"))
    return [Path("README.md"), *docs]


def _lines(path: Path, root: Path) -> list[str]:
    return (root / path).read_text(encoding="utf-8").splitlines()


def _prose_lines(lines: list[str]) -> Iterator[tuple[int, str]]:
    """(1-based number, line) of every line outside fenced code, fences included as code."""
    opening: str | None = None
    for number, line in enumerate(lines, start=1):
        fence = FENCE.match(line)
        if opening is None:
            if fence is not None:
                opening = fence["fence"]
                continue
            yield number, line
        elif (
            fence is not None
            and fence["fence"][0] == opening[0]
            and len(fence["fence"]) >= len(opening)
            and not fence["info"].strip()
        ):
            opening = None


def runnable_marks(path: Path, root: Path = REPO_ROOT) -> list[int]:
    """The lines (1-based) of the runnable marks of the doc at ``path``, outside code."""
    lines = _lines(path, root)
    return [number for number, line in _prose_lines(lines) if line.strip() == RUNNABLE_MARK]


def runnable_blocks(path: Path, root: Path = REPO_ROOT) -> list[ShellBlock]:
    """The runnable shell blocks of the doc at ``path`` (relative to ``root``), in
    file order; raises DocFormatError, naming the line, for a mark not directly above a
    ```` ```sh ```` fence or a block with no closing fence."""
    lines = _lines(path, root)
    blocks = []
    for number in runnable_marks(path, root):
        if number >= len(lines) or lines[number].strip() != SHELL_FENCE:
            raise DocFormatError(
                f"{path}:{number}: {RUNNABLE_MARK} must be directly above a {SHELL_FENCE} fence"
            )
        body = []
        for close in range(number + 1, len(lines)):
            if lines[close].strip() == "```":
                break
            body.append(lines[close])
        else:
            raise DocFormatError(f"{path}:{number + 1}: the {SHELL_FENCE} block never closes")
        blocks.append(ShellBlock(path, number + 2, "\n".join(body)))
    return blocks


def links(path: Path, root: Path = REPO_ROOT) -> list[Link]:
    """Every markdown link and image of the doc at ``path`` outside code (fenced or inline)."""
    found = []
    for number, line in _prose_lines(_lines(path, root)):
        prose = INLINE_CODE.sub("", line)
        for match in LINK.finditer(prose):
            found.append(Link(path, number, match["target"].strip("<>")))
    return found


def is_local(target: str) -> bool:
    """Whether a link target is a file of the repository (no scheme, not only an anchor)."""
    return not SCHEME.match(target) and not target.startswith("#")


def anchor(title: str) -> str:
    """GitHub's anchor of a heading: lower case, code marks and punctuation dropped, spaces to
    hyphens (letters of any script, digits, ``_`` and ``-`` kept)."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", title)  # a link in a heading: its text
    return re.sub(r"[^\w\- ]", "", text.lower()).replace(" ", "-")


def anchors(path: Path, root: Path = REPO_ROOT) -> set[str]:
    """The anchors of every heading of the doc at ``path`` (a repeated heading gets -1, -2)."""
    seen: dict[str, int] = {}
    found = set()
    for _number, line in _prose_lines(_lines(path, root)):
        heading = HEADING.match(line)
        if heading is None:
            continue
        base = anchor(heading["title"])
        count = seen.get(base, 0)
        seen[base] = count + 1
        found.add(base if count == 0 else f"{base}-{count}")
    return found


def outside_paths(path: Path, root: Path = REPO_ROOT) -> list[str]:
    """``file:line: what 'text'`` for every path outside the repository (``root``) that the
    markdown file at ``path`` names, code included."""
    folder = (root / path).parent
    problems = []
    for number, line in enumerate(_lines(path, root), start=1):
        for match in PARENT_PATH.finditer(line):
            if not (folder / match.group(0)).resolve().is_relative_to(root.resolve()):
                problems.append(f"{path}:{number}: a path above the repository {match.group(0)!r}")
        for pattern, what in OUTSIDE_PATHS:
            for match in pattern.finditer(line):
                problems.append(f"{path}:{number}: {what} {match.group(0)!r}")
    return problems

"""The documentation: every relative link in README.md and docs/*.md resolves (the file, and for a
markdown file the #anchor of one of its headings, as GitHub makes anchors), the README stays short,
and no tracked file points outside the repository at the shared design notes."""

from __future__ import annotations

import re
import subprocess
import unicodedata
from pathlib import Path
from urllib.parse import unquote

import pytest

REPO = Path(__file__).resolve().parents[2]
README_MAX_LINES = 300
# Built from parts so that this file does not mention what it looks for.
OUTSIDE_SHARED = ".." + "/shared"

FENCE = re.compile(r"^\s*(`{3,}|~{3,})")
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
# [text](target "title") and ![alt](target): the text may hold one level of brackets, the target
# one level of parentheses.
INLINE_LINK = re.compile(
    r"""!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]   # [text] or ![alt]
        \(\s*<?([^()\s<>]*(?:\([^()\s]*\)[^()\s<>]*)*)>?   # (target
        (?:\s+["'(].*?["')])?\s*\)                 #  "title")""",
    re.VERBOSE,
)
REFERENCE_DEFINITION = re.compile(r"^ {0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$")
HTML_ANCHOR = re.compile(r"<a\s[^>]*(?:id|name)=[\"']([^\"']+)[\"']", re.IGNORECASE)
CODE_SPAN = re.compile(r"(`+)(.+?)\1")
SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")


def doc_files(repo: Path = REPO) -> list[Path]:
    return [repo / "README.md", *sorted((repo / "docs").glob("*.md"))]


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks, with inline code spans blanked."""
    lines: list[tuple[int, str]] = []
    fence: str | None = None
    for number, line in enumerate(text.splitlines(), 1):
        match = FENCE.match(line)
        if fence is None and match:
            fence = match.group(1)[0] * 3
            continue
        if fence is not None:
            if line.strip().startswith(fence):
                fence = None
            continue
        lines.append((number, CODE_SPAN.sub(lambda m: " " * len(m.group(0)), line)))
    return lines


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: its text without markup, lower case, punctuation other
    than '-' and '_' dropped, each space a '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # links and images: their text
    text = re.sub(r"<[^>]+>", "", text)  # inline HTML
    text = text.replace("`", "").replace("*", "")
    text = unicodedata.normalize("NFC", text).strip().lower()
    text = "".join(c for c in text if c in "-_ " or unicodedata.category(c)[0] in "LN")
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every anchor a reader can link to in a markdown file: its headings' (a repeated heading
    gets -1, -2, ...) and explicit <a id=...>/<a name=...>."""
    found: set[str] = set()
    seen: dict[str, int] = {}
    text = path.read_text(encoding="utf-8")
    outside_code = {number for number, _ in prose_lines(text)}
    for number, line in enumerate(text.splitlines(), 1):
        if number not in outside_code:
            continue
        found.update(HTML_ANCHOR.findall(line))
        match = HEADING.match(line)
        if match:
            base = github_anchor(match.group(2))
            count = seen.get(base, 0)
            seen[base] = count + 1
            found.add(base if count == 0 else f"{base}-{count}")
    return found


def links(path: Path) -> list[tuple[int, str]]:
    """(line number, target) of every link and image in the prose of a markdown file."""
    out: list[tuple[int, str]] = []
    for number, line in prose_lines(path.read_text(encoding="utf-8")):
        out.extend((number, target) for target in INLINE_LINK.findall(line))
        definition = REFERENCE_DEFINITION.match(line)
        if definition:
            out.append((number, definition.group(1)))
    return out


def broken_links(path: Path, repo: Path = REPO) -> list[str]:
    """`FILE:LINE: target (why)` for each relative link of `path` that does not resolve."""
    problems: list[str] = []
    for number, target in links(path):
        if not target or SCHEME.match(target) or target.startswith("//"):
            continue  # external (http:, mailto:, ...), not ours to check
        file_part, _, anchor = target.partition("#")
        dest = path if not file_part else (path.parent / unquote(file_part)).resolve()
        where = f"{path.relative_to(repo)}:{number}: {target}"
        if not dest.exists():
            problems.append(f"{where} (no such file)")
        elif anchor and dest.suffix == ".md" and unquote(anchor) not in anchors(dest):
            problems.append(f"{where} (no heading with anchor #{anchor} in {dest.name})")
    return problems


@pytest.mark.parametrize("doc", doc_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(doc: Path) -> None:
    problems = broken_links(doc)
    assert not problems, "broken links:\n" + "\n".join(problems)


def test_the_readme_is_at_most_300_lines() -> None:
    count = len((REPO / "README.md").read_text(encoding="utf-8").splitlines())
    assert count <= README_MAX_LINES, f"README.md has {count} lines; move detail into docs/"


def test_no_tracked_file_refers_outside_the_repository_to_shared() -> None:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    hits = []
    for name in files.decode().split("\0"):
        path = REPO / name
        if not name or not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary
        hits += [f"{name}:{n}" for n, line in enumerate(text.splitlines(), 1) if OUTSIDE_SHARED in line]
    assert not hits, f"{OUTSIDE_SHARED} is outside the repository; link docs/architecture.md instead: {hits}"


@pytest.mark.parametrize(
    ("heading", "anchor"),
    [
        ("Many machines: `--shard`", "many-machines---shard"),
        ("The JSON output and `schema_version`", "the-json-output-and-schema_version"),
        ("Exporting models (`scripts/export.py`)", "exporting-models-scriptsexportpy"),
        ("Output (JSON schema version 1)", "output-json-schema-version-1"),
        ("Install: two commands on a fresh machine", "install-two-commands-on-a-fresh-machine"),
        ("What bf16 changes", "what-bf16-changes"),
        ("Ablation on synthetic clips", "ablation-on-synthetic-clips"),
    ],
)
def test_anchors_are_made_as_github_makes_them(heading: str, anchor: str) -> None:
    assert github_anchor(heading) == anchor


def test_a_broken_file_or_anchor_is_reported(tmp_path: Path) -> None:
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("# Title\n\n## Two words\n\n## Two words\n", encoding="utf-8")
    readme = tmp_path / "README.md"
    readme.write_text(
        "# Top\n\n"
        "[ok](docs/a.md) [ok](docs/a.md#two-words) [ok](docs/a.md#two-words-1) [ok](#top) ![ok](docs/a.md)\n"
        "[web](https://example.com/x.md#nowhere) `[code](missing.md)`\n\n"
        "```\n[fenced](missing.md)\n```\n\n"
        "[gone](docs/missing.md) [bad](docs/a.md#three-words) [bad](#nowhere)\n"
        "[ref]: docs/also-missing.md\n",
        encoding="utf-8",
    )
    problems = broken_links(readme, tmp_path)
    assert [p.split(": ", 1)[1] for p in problems] == [
        "docs/missing.md (no such file)",
        "docs/a.md#three-words (no heading with anchor #three-words in a.md)",
        "#nowhere (no heading with anchor #nowhere in README.md)",
        "docs/also-missing.md (no such file)",
    ]

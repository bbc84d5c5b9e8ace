"""The documentation cannot drift from the tree: links resolve, named files exist, the README stays short.

Checked in README.md, docs/*.md, benchmarks/README.md and CHANGES.md:
- every relative Markdown link ``[text](path#anchor)`` names an existing file or folder, and an
  ``#anchor`` names a heading of the target (GitHub's slugs);
- every repository path written in backticks (``pipeline/label/job.py``, ``harpnext/model/``,
  ``tests/pipeline/test_fuzz.py::test_name``) exists, and a ``::name`` is defined in that file;
- every script a fenced command runs (``python benchmarks/bench_label.py``) exists;
- README.md is at most ``README_MAX_LINES`` lines: the details live in docs/;
- the pages say what the product is, not who worked on it when (no "session", "wave", "developer").
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README_MAX_LINES = 220
# Top-level folders whose paths the docs name; a path into one of them must exist.
TREE_ROOTS = ("pipeline", "harpnext", "tests", "benchmarks", "schemas", "examples", "docs", ".ci")
# Files the code writes when it runs, named in the docs but not kept in the tree.
GENERATED = {"benchmarks/gpu/gpu_bench.json"}
# Words of a work log, not of documentation.
NARRATIVE = re.compile(r"\b(sessions?|waves?|developers?)\b", re.IGNORECASE)

FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.MULTILINE | re.DOTALL)
INDENTED_CODE = re.compile(r"^(?: {4}|\t).*$", re.MULTILINE)
CODE_SPAN = re.compile(r"(`+)(.+?)\1", re.DOTALL)
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^(#{1,6})[ \t]+(.+?)[ \t#]*$", re.MULTILINE)
TREE_PATH = re.compile(
    r"^(?:\.\./)?((?:" + "|".join(re.escape(r) for r in TREE_ROOTS) + r")/[\w./-]*?)(?:::(\w+))?$"
)
SCRIPT_IN_COMMAND = re.compile(
    r"(?<![\w/.])((?:" + "|".join(re.escape(r) for r in TREE_ROOTS) + r")/[\w/.-]+\.(?:py|sh))\b"
)


def doc_files() -> list[Path]:
    """The Markdown files held to these rules (README.md and docs/ must exist)."""
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    files += [p for p in (ROOT / "benchmarks" / "README.md", ROOT / "CHANGES.md") if p.exists()]
    return files


def _name(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def prose(text: str) -> str:
    """The text without fenced or indented code blocks, where links and headings are not Markdown."""
    return INDENTED_CODE.sub("", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: rendered text, lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link renders as its text
    text = re.sub(r"<[^>]+>", "", text).replace("`", "").replace("*", "")
    text = re.sub(r"(?<!\w)_+|_+(?!\w)", "", text)  # emphasis underscores, not snake_case ones
    text = re.sub(r"[^\w\- ]", "", text.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every anchor GitHub gives the headings of ``path``, repeated headings numbered -1, -2, ..."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for match in HEADING.finditer(prose(path.read_text(encoding="utf-8"))):
        base = slug(match.group(2))
        count = seen.get(base, 0)
        seen[base] = count + 1
        out.add(base if count == 0 else f"{base}-{count}")
    return out


def links(path: Path) -> Iterator[str]:
    """The targets of the Markdown links and images of ``path``, outside code."""
    text = CODE_SPAN.sub("", prose(path.read_text(encoding="utf-8")))
    for match in LINK.finditer(text):
        yield match.group(1)


def broken_links(path: Path) -> list[str]:
    """Why each relative link of ``path`` does not resolve (empty when all do)."""
    problems = []
    for target in links(path):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):  # https:, mailto: ...
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            problems.append(f"{target}: no such file")
        elif anchor and dest.is_file() and dest.suffix == ".md" and anchor not in anchors(dest):
            problems.append(f"{target}: no heading #{anchor} in {dest.name}")
    return problems


def tree_paths(path: Path) -> Iterator[tuple[str, str | None]]:
    """(path, ::name or None) for each repository path written in backticks in ``path``."""
    for match in CODE_SPAN.finditer(path.read_text(encoding="utf-8")):
        named = TREE_PATH.match(match.group(2).strip())
        if named and not re.search(r"[*<>{}]|\.\.\.", named.group(1)):
            yield named.group(1), named.group(2)


def missing_paths(path: Path) -> list[str]:
    """Repository paths named in ``path`` (backticks, fenced commands) that the tree does not hold."""
    problems = []
    for rel, name in tree_paths(path):
        if rel in GENERATED:
            continue
        dest = ROOT / rel
        if not dest.exists():
            problems.append(f"`{rel}` does not exist")
        elif name and not re.search(rf"^\s*(?:async\s+)?(?:def|class)\s+{name}\b", dest.read_text(), re.M):
            problems.append(f"`{rel}::{name}`: no def or class {name} there")
    for block in FENCE.finditer(path.read_text(encoding="utf-8")):
        for script in SCRIPT_IN_COMMAND.findall(block.group(0)):
            if not (ROOT / script).exists():
                problems.append(f"{script} (run in a code block) does not exist")
    return problems


@pytest.mark.parametrize("path", doc_files(), ids=_name)
def test_every_relative_link_resolves(path: Path) -> None:
    assert broken_links(path) == []


@pytest.mark.parametrize("path", doc_files(), ids=_name)
def test_every_named_file_exists(path: Path) -> None:
    assert missing_paths(path) == []


@pytest.mark.parametrize("path", doc_files(), ids=_name)
def test_no_work_log_words(path: Path) -> None:
    found = [
        f"line {n}: {m.group(0)}"
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        for m in NARRATIVE.finditer(line)
    ]
    assert found == []


def test_the_readme_stays_short() -> None:
    lines = (ROOT / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines; move details to docs/"


def test_the_checks_catch_a_broken_link_a_wrong_anchor_and_a_missing_file(tmp_path: Path) -> None:
    """The checks above can fail: a page with one of each fault is caught, a correct one is not."""
    (tmp_path / "other.md").write_text("# Other page\n\n## The `label` job\n", encoding="utf-8")
    page = tmp_path / "page.md"
    page.write_text(
        "# Page\n\n[ok](other.md#the-label-job) [gone](missing.md) [bad](other.md#nowhere) "
        "[self](#page) `pipeline/no_such_module.py` `pipeline/cli.py` `pipeline/cli.py::no_such_name`\n\n"
        "```bash\npython benchmarks/no_such_script.py  # [not a link](nowhere.md)\n```\n",
        encoding="utf-8",
    )
    assert broken_links(page) == [
        "missing.md: no such file",
        "other.md#nowhere: no heading #nowhere in other.md",
    ]
    assert missing_paths(page) == [
        "`pipeline/no_such_module.py` does not exist",
        "`pipeline/cli.py::no_such_name`: no def or class no_such_name there",
        "benchmarks/no_such_script.py (run in a code block) does not exist",
    ]


def test_slugs_follow_github() -> None:
    assert slug("Labelling a fleet: `harpnext fleet`") == "labelling-a-fleet-harpnext-fleet"
    assert slug("Memory and precision") == "memory-and-precision"
    assert slug("MCAP → MCAP, 1,000 scans") == "mcap--mcap-1000-scans"
    assert slug("The `retain_freed_memory` call") == "the-retain_freed_memory-call"

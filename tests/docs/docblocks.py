"""The code blocks of the user documents and the doc-example marker each one carries.

A marker is an HTML comment on the last non-blank line before a block (visible in the Markdown
source, hidden on the rendered page); it says which test runs the block, or why none does:

    <!-- doc-example: run by tests/docs/test_doc_examples.py::test_record_replay_info (a note) -->
    <!-- doc-example: not run: needs a Docker engine (CI has none) -->

Blocks are found with markdown-it-py (CommonMark), so indented code blocks count as well as fenced ones.
The same parse finds the commands quoted inline in prose (`` `swarmtrack up --detectors 2` ``,
`` `make results-speed` ``, `` `.venv/bin/python -m swarmtrack_eval run ...` ``): :func:`inline_commands`.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

from markdown_it import MarkdownIt

REPO = Path(__file__).resolve().parents[2]
DOCUMENTS = ("README.md", "docs/**/*.md", "training/README.md", "CHANGELOG.md")
MARKER = re.compile(r"<!--\s*doc-example:\s*(.*?)\s*-->")
RUN_BY = re.compile(r"run by (?P<test>tests/\S+\.py::\w+)(?: \((?P<note>.+)\))?")
NOT_RUN = re.compile(r"not run: (?P<reason>\S.*)")
TEST_REFERENCE = re.compile(r"tests/[\w/.-]+\.py::\w+")
# An inline code span that is a command of this repository: the launcher, a make target, one of
# our Python modules or scripts (the training venv's commands are the training tests' business).
INLINE_COMMAND = re.compile(r"(?:\.venv/bin/)?swarmtrack [a-z]|make [a-z]|(?:\.venv/bin/)?python -m swarmtrack_(?!train)"
                            r"|\.venv/bin/python [\w/]+\.py")


@dataclass(frozen=True)
class Block:
    document: str  # relative to the repo
    line: int  # 1-based: the opening fence, or an indented block's first line
    info: str  # the fence's language ("" for none, and for indented blocks)
    text: str
    marker: str | None  # what follows "doc-example:", None without a marker

    @property
    def where(self) -> str:
        return f"{self.document}:{self.line}"

    @property
    def run_by(self) -> str | None:
        match = RUN_BY.fullmatch(self.marker or "")
        return match["test"] if match else None


def documents() -> list[Path]:
    return sorted({path for pattern in DOCUMENTS for path in REPO.glob(pattern)})


def blocks_of(text: str, document: str) -> list[Block]:
    """The code blocks of one Markdown text, with their markers."""
    lines = text.splitlines()
    blocks = []
    for token in MarkdownIt("commonmark").parse(text):
        if token.type not in ("fence", "code_block"):
            continue
        start = token.map[0]
        before = next((line for line in reversed(lines[:start]) if line.strip()), "")
        marker = MARKER.fullmatch(before.strip())
        blocks.append(Block(document, start + 1, token.info.strip(), token.content, marker[1] if marker else None))
    return blocks


@dataclass(frozen=True)
class InlineCommand:
    document: str
    line: int  # 1-based: the line of the paragraph or cell the span is in
    text: str  # the span's content, a line break inside it read as a space

    @property
    def where(self) -> str:
        return f"{self.document}:{self.line}"


def inline_commands_of(text: str, document: str) -> list[InlineCommand]:
    """The inline code spans of one Markdown text (prose and tables, not code blocks) that are commands."""
    found = []
    for token in MarkdownIt("commonmark").enable("table").parse(text):
        for child in token.children or ():
            if child.type == "code_inline" and INLINE_COMMAND.match(child.content):
                found.append(InlineCommand(document, token.map[0] + 1, child.content))
    return found


def inline_commands() -> list[InlineCommand]:
    return [command for path in documents()
            for command in inline_commands_of(path.read_text(encoding="utf-8"), str(path.relative_to(REPO)))]


def all_blocks() -> list[Block]:
    """Every code block of the documents, in document order (read afresh: others edit them)."""
    return [block for path in documents()
            for block in blocks_of(path.read_text(encoding="utf-8"), str(path.relative_to(REPO)))]


def names_a_test(reference: str) -> bool:
    """Whether ``tests/x.py::test_y`` names a test function of that file (at module level or in a class)."""
    file, name = reference.split("::")
    path = REPO / file
    if not path.is_file():
        return False
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return any(isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == name
               for node in ast.walk(tree))


def marker_problems(block: Block) -> list[str]:
    """What is wrong with a block's marker: missing, malformed, or naming a test that does not exist."""
    if block.marker is None:
        return [f"{block.where}: no '<!-- doc-example: run by tests/...::test_x -->' or "
                "'<!-- doc-example: not run: why -->' marker on the line before this block"]
    if not (RUN_BY.fullmatch(block.marker) or NOT_RUN.fullmatch(block.marker)):
        return [f"{block.where}: malformed doc-example marker {block.marker!r}"]
    return [f"{block.where}: its marker names {reference}, which does not exist"
            for reference in TEST_REFERENCE.findall(block.marker) if not names_a_test(reference)]

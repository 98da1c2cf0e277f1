"""mkdocs hook: the repository files the pages link to outside docs/ (results/*.md, their plots,
training/README.md, CHANGELOG.md, ...) become files of the site under ``repo/``, and the links are
rewritten to them, so every link works in the built site, offline, and ``--strict`` checks it.

A linked Markdown file's own links are followed in turn; links into docs/ from such a file point
at the docs page.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

from mkdocs.structure.files import File

PREFIX = "repo/"
# ](target) or ](target#anchor) of a Markdown link or image; absolute URLs are left alone.
LINK = re.compile(r"(\]\()(?![a-z]+:|/|#)([^)\s#]+)")


def _roots(config) -> tuple[Path, Path]:
    docs = Path(config.docs_dir).resolve()
    return docs, docs.parent


def _real_path(file: File, docs: Path, root: Path) -> Path:
    if file.src_uri.startswith(PREFIX):
        return root / file.src_uri.removeprefix(PREFIX)
    return docs / file.src_uri


def _site_uri(target: Path, docs: Path, root: Path) -> str | None:
    """Where ``target`` (a real path) lives in the site, or None for a path outside the repository."""
    if target.is_relative_to(docs):
        return target.relative_to(docs).as_posix()
    if target.is_relative_to(root):
        return PREFIX + target.relative_to(root).as_posix()
    return None


def on_files(files, config):
    docs, root = _roots(config)
    added: set[Path] = set()
    todo = [Path(f.abs_src_path) for f in files if f.src_uri.endswith(".md")]
    while todo:
        source = todo.pop()
        for target in LINK.findall(source.read_text(encoding="utf-8")):
            path = (source.parent / target[1]).resolve()
            if path in added or path.is_relative_to(docs) or not path.is_relative_to(root) or not path.is_file():
                continue
            added.add(path)
            files.append(File.generated(config, _site_uri(path, docs, root), abs_src_path=str(path)))
            if path.suffix == ".md":
                todo.append(path)
    return files


def on_page_markdown(markdown: str, page, config, files):
    docs, root = _roots(config)
    here = _real_path(page.file, docs, root).parent
    page_dir = posixpath.dirname(page.file.src_uri)

    def relink(match: re.Match) -> str:
        uri = _site_uri((here / match[2]).resolve(), docs, root)
        if uri is None:
            return match[0]
        return match[1] + posixpath.relpath(uri, page_dir or ".")

    return LINK.sub(relink, markdown)

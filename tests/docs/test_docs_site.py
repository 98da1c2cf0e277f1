"""The docs site (mkdocs.yml, docs/): it builds with ``--strict`` and without the network, every page
is in its navigation, the API page is the running app's own OpenAPI document, the generated tables
sit on its pages, and the README's pictures are there (issue 31)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from docblocks import REPO

pytestmark = pytest.mark.timeout(300)
MKDOCS = Path(sys.executable).parent / "mkdocs"


def hook(name: str):
    spec = importlib.util.spec_from_file_location(f"docs_hook_{name}", REPO / "docs" / "_hooks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def nav_pages(entries) -> list[str]:
    pages = []
    for entry in entries:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        pages += nav_pages(value) if isinstance(value, list) else [value]
    return pages


def config() -> dict:
    class Loader(yaml.SafeLoader):  # mkdocs.yml names a Python function (the mermaid fence's format)
        pass

    Loader.add_multi_constructor("tag:yaml.org,2002:python/name:", lambda loader, suffix, node: suffix)
    return yaml.load((REPO / "mkdocs.yml").read_text(), Loader=Loader)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The site as `make docs` builds it (here into a temporary folder), with every warning an error."""
    out = tmp_path_factory.mktemp("site")
    done = subprocess.run([str(MKDOCS), "build", "--strict", "--site-dir", str(out)], cwd=REPO, capture_output=True,
                          text=True, timeout=240, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


def test_every_page_is_in_the_nav():
    nav = nav_pages(config()["nav"])
    pages = {str(p.relative_to(REPO / "docs")) for p in (REPO / "docs").rglob("*.md")}
    assert pages <= set(nav), sorted(pages - set(nav))
    assert "history-postgresql.md" in nav and "repo/training/README.md" in nav and "repo/CHANGELOG.md" in nav


def test_the_build_fetches_nothing():
    """Material's default loads Google Fonts; the mermaid diagrams render in the reader's browser."""
    assert config()["theme"]["font"] is False


def test_the_site_builds_strict_with_the_api_reference(site):
    from swarmtrack_shared.settings import build_settings

    from swarmtrack_api.app import create_app
    from swarmtrack_api.settings import ApiSettings

    served = create_app(build_settings(ApiSettings, environ={})).openapi()
    assert json.loads((site / "api" / "openapi.json").read_text()) == served
    page = (site / "api" / "index.html").read_text()
    for path, operations in served["paths"].items():
        for method in operations:
            assert f"{method.upper()} <code>{path}</code>" in page, (method, path)
    assert all(f'id="{name.lower()}"' in page for name in served["components"]["schemas"])
    assert "fonts.googleapis.com" not in (site / "index.html").read_text()
    # Linked repository files are pages of the site too, so their links work offline.
    assert (site / "repo" / "training" / "index.html").is_file() and (site / "repo" / "results").is_dir()


def test_the_reference_follows_the_document():
    """A route or a schema added to the app shows on the page; a page without its placeholder is refused."""
    openapi = hook("openapi")
    doc = json.loads(json.dumps(openapi.openapi()))
    doc["paths"]["/api/v1/new"] = {"get": {"summary": "New", "description": "a ``new`` route",
                                           "parameters": [{"name": "n", "in": "query", "required": True,
                                                           "schema": {"type": "integer"}, "description": "how many"}],
                                           "responses": {"200": {"description": "OK"}}}}
    doc["components"]["schemas"]["NewPublic"] = {"properties": {"v": {"type": "array", "items": {"type": "number"},
                                                                      "minItems": 3, "maxItems": 3}}}
    text = openapi.reference(doc)
    assert "#### GET `/api/v1/new`\n\n*New.* a `new` route" in text
    assert "| `n` | query | `integer` | required | how many |" in text
    assert "### NewPublic" in text and "| `v` (optional) | array of 3 `number` |  |" in text

    class Page:
        class file:
            src_uri = "api.md"

    with pytest.raises(ValueError, match="placeholder|openapi:reference"):
        openapi.on_page_markdown("# The API\n", Page, None, None)


def test_the_generated_tables_sit_on_pages_of_the_site():
    from swarmtrack_eval import doctables

    nav = set(nav_pages(config()["nav"]))
    for section in doctables.SECTIONS:
        if section.doc.startswith("docs/"):
            assert section.doc.removeprefix("docs/") in nav, section.name
        else:
            assert section.doc == "training/README.md" or section.doc.startswith("results/"), section.doc


def test_the_readme_is_short_and_shows_both_pictures():
    readme = (REPO / "README.md").read_text()
    assert len(readme.splitlines()) <= 120
    for image in ("docs/images/dashboard.png", "docs/images/tracks-3d.png"):
        assert f"]({image})" in readme and (REPO / image).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "docs/make_images.py" in readme and (REPO / "docs" / "make_images.py").is_file()

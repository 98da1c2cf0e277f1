"""mkdocs hook: the API page's reference, rendered at build time from the running app's own
OpenAPI document (``create_app(settings).openapi()``, as ``/openapi.json`` serves it with the
default settings: no API key), so it cannot fall behind the code. The page's
``<!-- openapi:reference -->`` line becomes the routes and the schemas; the document itself is
added to the site as ``api/openapi.json``.
"""

from __future__ import annotations

import json
from functools import cache

from mkdocs.structure.files import File

PLACEHOLDER = "<!-- openapi:reference -->"
PAGE = "api.md"
JSON_URI = "api/openapi.json"


@cache
def openapi() -> dict:
    from swarmtrack_shared.settings import build_settings

    from swarmtrack_api.app import create_app
    from swarmtrack_api.settings import ApiSettings

    # environ={}: the documented defaults, whatever SWARMTRACK_API_* this shell has set.
    return create_app(build_settings(ApiSettings, environ={})).openapi()


def _rst(text: str) -> str:
    """FastAPI docstrings use ``double backticks``; Markdown wants single ones."""
    return text.replace("``", "`").strip()


def _cell(text: str) -> str:
    return " ".join(_rst(text).split()).replace("|", "\\|")


def type_of(schema: dict) -> str:
    """A JSON Schema as a short Markdown phrase: `string`, array of `integer`, [TrackPublic](#...)."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        return f"[{name}](#{name.lower()})"
    for key in ("anyOf", "oneOf"):
        if key in schema:
            return " or ".join(type_of(s) for s in schema[key])
    if "enum" in schema:
        return " \\| ".join(f"`{v}`" for v in schema["enum"])
    if schema.get("type") == "array":
        size = schema.get("minItems")
        fixed = f"{size} " if size is not None and size == schema.get("maxItems") else ""
        return f"array of {fixed}{type_of(schema.get('items', {}))}"
    if "additionalProperties" in schema and schema.get("type") == "object":
        return f"object of {type_of(schema['additionalProperties'] or {})}"
    return f"`{schema.get('type', 'any')}`"


def _parameters(op: dict) -> list[str]:
    rows = ["| parameter | in | type | default | what |", "|---|---|---|---|---|"]
    for p in op.get("parameters", []):
        schema = p.get("schema", {})
        default = f"`{json.dumps(schema['default'])}`" if "default" in schema else ("required" if p.get("required")
                                                                                  else "")
        rows.append(f"| `{p['name']}` | {p['in']} | {type_of(schema)} | {default} | "
                    f"{_cell(p.get('description', ''))} |")
    return rows if len(rows) > 2 else []


def _responses(op: dict) -> list[str]:
    lines = []
    for code, response in op.get("responses", {}).items():
        media = ", ".join(f"`{kind}` {type_of(c['schema'])}" if "schema" in c else f"`{kind}`"
                          for kind, c in response.get("content", {}).items())
        lines.append(f"- **{code}** {_cell(response.get('description', ''))}" + (f": {media}" if media else ""))
    return lines


def _schema(name: str, schema: dict) -> list[str]:
    lines = [f"### {name}", ""]
    if schema.get("description"):
        lines += [_rst(schema["description"]), ""]
    required = set(schema.get("required", []))
    rows = [f"| `{field}`{'' if field in required else ' (optional)'} | {type_of(s)} | "
            f"{_cell(s.get('description', ''))} |" for field, s in schema.get("properties", {}).items()]
    if rows:
        lines += ["| field | type | what |", "|---|---|---|", *rows, ""]
    return lines


def reference(doc: dict) -> str:
    """The reference as Markdown: the service's description, every route, every schema."""
    info = doc["info"]
    lines = [f"Rendered from the app's OpenAPI {doc['openapi']} document ({info['title']} {info['version']}; "
             f"the file: [openapi.json](api/openapi.json), also served at `/openapi.json`, browsable at `/docs`).", "",
             _rst(info.get("description", "")), "", "### Routes", ""]
    for path, operations in doc["paths"].items():
        for method, op in operations.items():
            lines += [f"#### {method.upper()} `{path}`", "", f"*{op.get('summary', '')}.* "
                      + _rst(op.get("description", "")), ""]
            parameters = _parameters(op)
            lines += [*parameters, ""] if parameters else []
            lines += [*_responses(op), ""]
    lines += ["## Schemas", ""]
    for name, schema in doc.get("components", {}).get("schemas", {}).items():
        lines += _schema(name, schema)
    return "\n".join(lines)


def on_files(files, config):
    files.append(File.generated(config, JSON_URI, content=json.dumps(openapi(), indent=2)))
    return files


def on_page_markdown(markdown: str, page, config, files):
    if page.file.src_uri != PAGE:
        return markdown
    if PLACEHOLDER not in markdown:
        raise ValueError(f"{PAGE} lost its {PLACEHOLDER} line: the API reference has nowhere to go")
    return markdown.replace(PLACEHOLDER, reference(openapi()))

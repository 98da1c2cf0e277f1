"""The OpenAPI document as the running service behaves: what FastAPI generates, then made true
to the settings and readable by every OpenAPI 3.1 tool.

* Security: the ``X-API-Key`` scheme (and the 401 answer) is declared only when ``api_key`` is
  configured. Without a key every route answers without one, and a schema that said otherwise
  would be wrong for every client generated from it.
* Fixed-length arrays of one item type (``Vec3``, ``Mat3``, ``BoxXYXY``) are written as ``items``
  plus ``minItems == maxItems`` instead of ``prefixItems``: the same set of values, valid in every
  JSON Schema draft, so tools that rewrite 2020-12 ``prefixItems`` into the draft-7 list form of
  ``items`` (schemathesis does, and then rejects its own result as OpenAPI 3.1) read it unchanged.
* Errors are JSON: FastAPI files a streaming route's 4xx/5xx models under the route's own media
  type (``text/event-stream``), but HTTPException and validation errors always answer JSON.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import FastAPI

_METHODS = ("get", "put", "post", "delete", "options", "head", "patch", "trace")


def install_openapi(app: FastAPI, *, keyed: bool) -> None:
    """Replace ``app.openapi`` (what /openapi.json and /docs serve) by the adjusted document,
    built once on first use like FastAPI's own."""
    generate: Callable[[], dict[str, Any]] = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = generate()
            if not keyed:
                drop_security(schema)
            json_errors(schema)
            homogeneous_tuples(schema)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]  (FastAPI's documented way to customise it)


def drop_security(schema: dict[str, Any]) -> None:
    """No key configured: no operation requires one, and none can answer 401."""
    for item in schema.get("paths", {}).values():
        for method in _METHODS:
            operation = item.get(method)
            if operation is None or not operation.pop("security", None):
                continue
            operation.get("responses", {}).pop("401", None)
    components = schema.get("components", {})
    components.pop("securitySchemes", None)


def json_errors(schema: dict[str, Any]) -> None:
    """Every error answer (4xx, 5xx) documented as ``application/json``, as it is sent."""
    for item in schema.get("paths", {}).values():
        for method in _METHODS:
            for code, response in item.get(method, {}).get("responses", {}).items():
                content = response.get("content")
                if code[0] in "45" and content and "application/json" not in content:
                    response["content"] = {"application/json": {"schema": next(iter(content.values()))["schema"]}}


def homogeneous_tuples(node: Any) -> None:
    """``prefixItems`` of n equal schemas and exactly n items -> ``items`` with min/maxItems n."""
    if isinstance(node, dict):
        prefix = node.get("prefixItems")
        if (isinstance(prefix, list) and prefix and "items" not in node
                and all(item == prefix[0] for item in prefix)
                and node.get("minItems") == node.get("maxItems") == len(prefix)):
            node["items"] = node.pop("prefixItems")[0]
        for value in node.values():
            homogeneous_tuples(value)
    elif isinstance(node, list):
        for value in node:
            homogeneous_tuples(value)

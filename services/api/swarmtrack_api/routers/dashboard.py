"""The web dashboard: one static page (vanilla JS + canvas, no build step, nothing fetched from
elsewhere) that reads the same API as any client.

The page and its assets need no key: they hold no data. The page sends the key it was given
once as ``?key=`` on every request it makes (``X-API-Key``; ``?key=`` on the WebSocket).
"""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

STATIC_PACKAGE = ("swarmtrack_api", "static")
# Everything from this origin only; blob: for the preview images the page fetches with the key.
CONTENT_SECURITY_POLICY = ("default-src 'self'; img-src 'self' blob:; connect-src 'self'; script-src 'self'; "
                           "style-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")

router = APIRouter(include_in_schema=False)


def static_files() -> StaticFiles:
    """The dashboard's assets, read from the installed package (package data)."""
    return StaticFiles(packages=[STATIC_PACKAGE])


def _index_html() -> str:
    return resources.files(STATIC_PACKAGE[0]).joinpath(STATIC_PACKAGE[1], "index.html").read_text(encoding="utf-8")


@router.get("/", response_class=HTMLResponse)
@router.get("/dashboard", response_class=HTMLResponse)
def dashboard() -> HTMLResponse:
    return HTMLResponse(_index_html(), headers={"Content-Security-Policy": CONTENT_SECURITY_POLICY,
                                                "Cache-Control": "no-cache", "Referrer-Policy": "no-referrer",
                                                "X-Content-Type-Options": "nosniff"})

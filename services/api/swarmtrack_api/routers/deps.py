"""Dependencies shared by the routes: the runtime and the optional API key."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Security, WebSocket, WebSocketException, status
from fastapi.security import APIKeyHeader
from starlette.requests import HTTPConnection

from ..runtime import ApiRuntime

API_KEY_HEADER = "X-API-Key"
_api_key_header = APIKeyHeader(name=API_KEY_HEADER, auto_error=False,
                               description="required when the service is configured with api_key")


def get_runtime(connection: HTTPConnection) -> ApiRuntime:
    return connection.app.state.runtime


Runtime = Annotated[ApiRuntime, Depends(get_runtime)]


def _key_matches(runtime: ApiRuntime, supplied: str | None) -> bool:
    expected = runtime.settings.api_key
    if expected is None:
        return True
    # compare_digest: the time taken does not tell how much of the key was right.
    return supplied is not None and secrets.compare_digest(supplied.encode(), expected.get_secret_value().encode())


def require_api_key(runtime: Runtime, supplied: Annotated[str | None, Security(_api_key_header)] = None) -> None:
    if not _key_matches(runtime, supplied):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, detail=f"missing or wrong {API_KEY_HEADER} header",
                            headers={"WWW-Authenticate": "APIKey"})


def require_api_key_ws(websocket: WebSocket, runtime: Runtime) -> None:
    if not _key_matches(runtime, websocket.headers.get(API_KEY_HEADER)):
        raise WebSocketException(status.WS_1008_POLICY_VIOLATION, reason=f"missing or wrong {API_KEY_HEADER} header")

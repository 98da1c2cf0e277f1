"""Dependencies shared by the routes: the runtime, the optional API key, the strict query check
and the ``?class=`` filter of the track routes."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request, Security, WebSocket, WebSocketException, status
from fastapi.dependencies.models import Dependant
from fastapi.exceptions import RequestValidationError
from fastapi.security import APIKeyHeader, APIKeyQuery
from starlette.requests import HTTPConnection

from ..classes import CLASS_QUERY_DESCRIPTION, DEFAULT_CLASSES, ClassValues, class_ids
from ..models import ErrorPublic, InvalidRequestPublic
from ..runtime import ApiRuntime

API_KEY_HEADER = "X-API-Key"
#: Browsers cannot set headers on a WebSocket or an EventSource, so the streams also take the key
#: as ``?key=`` (the app redacts it from uvicorn's log lines).
API_KEY_QUERY = "key"
_api_key_header = APIKeyHeader(name=API_KEY_HEADER, auto_error=False,
                               description="required when the service is configured with api_key")
_api_key_query = APIKeyQuery(name=API_KEY_QUERY, auto_error=False,
                             description="the same key, for clients that cannot set headers (EventSource)")


#: Documented on every route that checks its query (422) and on those behind the key (401).
INVALID = {422: {"model": InvalidRequestPublic, "description": "invalid or unknown parameters"}}
GUARDED_RESPONSES = {401: {"model": ErrorPublic, "description": f"missing or wrong {API_KEY_HEADER} header"},
                     **INVALID}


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


def require_api_key_or_query(
    runtime: Runtime,
    header: Annotated[str | None, Security(_api_key_header)] = None,
    query: Annotated[str | None, Security(_api_key_query)] = None,
) -> None:
    """The key as the header or, for a browser's EventSource, as ``?key=`` (either one is enough,
    as the document's two security alternatives say)."""
    if not _key_matches(runtime, header if header is not None else query):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            detail=f"missing or wrong {API_KEY_HEADER} header or ?{API_KEY_QUERY}=",
                            headers={"WWW-Authenticate": "APIKey"})


def require_api_key_ws(websocket: WebSocket, runtime: Runtime) -> None:
    supplied = websocket.headers.get(API_KEY_HEADER)
    if supplied is None:
        supplied = websocket.query_params.get(API_KEY_QUERY)
    if not _key_matches(runtime, supplied):
        raise WebSocketException(status.WS_1008_POLICY_VIOLATION,
                                 reason=f"missing or wrong {API_KEY_HEADER} header or ?{API_KEY_QUERY}=")


def _query_names(dependant: Dependant) -> set[str]:
    """Every query parameter a route declares, its dependencies' included (by wire name). A walk of
    a few nodes per request: routes and dependants are unhashable, so there is nothing to cache on."""
    names = {field.alias for field in dependant.query_params}
    if isinstance(dependant.call, APIKeyQuery):  # a key in the query is a security scheme, not a parameter
        names.add(dependant.call.model.name)
    for sub in dependant.dependencies:
        names |= _query_names(sub)
    return names


def reject_unknown_query(request: Request) -> None:
    """A query parameter the route does not declare is a 422, not silently ignored: a typo such
    as ``?stauts=lost`` would otherwise return every track."""
    route = request.scope.get("route")
    dependant = getattr(route, "dependant", None)
    if dependant is None:
        return
    unknown = sorted(set(request.query_params) - _query_names(dependant))
    if unknown:
        raise RequestValidationError([{"type": "extra_forbidden", "loc": ("query", name),
                                       "msg": "unknown query parameter", "input": request.query_params.get(name)}
                                      for name in unknown])


#: The dependencies of every data route: the key, and no parameter the route does not know.
GUARDED = [Depends(require_api_key), Depends(reject_unknown_query)]
#: The same for the event stream, which also takes the key as ``?key=``.
GUARDED_STREAM = [Depends(require_api_key_or_query), Depends(reject_unknown_query)]
STREAM_RESPONSES = {401: {"model": ErrorPublic, "description": f"missing or wrong {API_KEY_HEADER} header "
                                                               f"or ?{API_KEY_QUERY}="}, **INVALID}



def class_selection(
    class_: Annotated[ClassValues, Query(alias="class", description=f"{CLASS_QUERY_DESCRIPTION}; drone when "
                                                                   "omitted")] = DEFAULT_CLASSES,
) -> tuple[int, ...] | None:
    return class_ids(class_)


#: The class filter of a track route as class ids (``None``: every class); drone unless ``?class=``.
Classes = Annotated[tuple[int, ...] | None, Depends(class_selection)]

"""Durable history: every stored track state, in capture-time order, paged with a cursor."""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Path, Query, status
from fastapi.responses import Response, StreamingResponse
from swarmtrack_shared.schemas import TrackStatusName, class_name

from ..models import ErrorPublic, HistoryPage, InvalidRequestPublic, TrackStatePublic, state_fields
from ..settings import HISTORY_LIMIT_MAX, INT64_MAX, RigId
from ..store import COLUMNS, CURSOR_PATTERN, Cursor, HistoryQuery, Region
from .deps import GUARDED, GUARDED_RESPONSES, Classes, Runtime

router = APIRouter(prefix="/api/v1", tags=["history"], dependencies=GUARDED,
                   responses=GUARDED_RESPONSES)

_ERRORS = {404: {"model": ErrorPublic, "description": "unknown track or rig, or a cursor no page returned"},
           409: {"model": ErrorPublic}, 422: {"model": InvalidRequestPublic}}
Limit = Annotated[int, Query(ge=1, le=HISTORY_LIMIT_MAX, description=f"states per page, at most {HISTORY_LIMIT_MAX}")]
CursorToken = Annotated[str | None, Query(pattern=CURSOR_PATTERN, description="the 'next' token of the previous "
                                                                            "page; a token of this form that no "
                                                                            "page returned is a 404")]
Bound = Annotated[float | None, Query()]


@dataclass
class TimeRange:
    start: float | None
    end: float | None


def time_range(
    start: Annotated[float | None, Query(description="first capture time (inclusive); after end: no states")] = None,
    end: Annotated[float | None, Query(description="last capture time (inclusive)")] = None,
) -> TimeRange:
    # start > end is an empty range (an empty answer), not a 422: a schema cannot relate two
    # parameters, and a client generated from it must not meet refusals it could not foresee.
    return TimeRange(start, end)


def region(min_x: Bound = None, min_y: Bound = None, min_z: Bound = None,
           max_x: Bound = None, max_y: Bound = None, max_z: Bound = None) -> Region | None:
    """World box in metres; a missing bound is open, a min above its max holds nothing. ``None``
    when no bound is given."""
    lows, highs = (min_x, min_y, min_z), (max_x, max_y, max_z)
    if all(v is None for v in (*lows, *highs)):
        return None
    return Region(tuple(-math.inf if v is None else v for v in lows),
                  tuple(math.inf if v is None else v for v in highs))


def parse_cursor(cursor: CursorToken = None) -> Cursor | None:
    if cursor is None:
        return None
    try:
        return Cursor.decode(cursor)
    except ValueError as exc:
        # Well-formed by the schema's pattern (a malformed one is a 422 before this), but no position.
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=str(exc)) from None


# Repeatable parameters are plain arrays (a query parameter cannot be null), empty when omitted.
Statuses = Annotated[tuple[TrackStatusName, ...],
                     Query(alias="status", description="only these statuses; every status when omitted")]


def _page(runtime: Runtime, query: HistoryQuery, limit: int, after: Cursor | None) -> Response:
    rows, next_cursor = runtime.history.page(query, limit, after)
    page = HistoryPage(data=[TrackStatePublic.of_row(row) for row in rows], count=len(rows),
                       next=next_cursor.encode() if next_cursor else None)
    # The page serialises itself: returned as a model, FastAPI would validate it again against
    # response_model and encode it through jsonable_encoder, most of the time of a 10,000-state page.
    return Response(page.model_dump_json(), media_type="application/json")


@router.get("/history", response_model=HistoryPage, responses=_ERRORS)
def history(
    runtime: Runtime,
    times: Annotated[TimeRange, Depends(time_range)],
    box: Annotated[Region | None, Depends(region)],
    after: Annotated[Cursor | None, Depends(parse_cursor)],
    classes: Classes,
    rig: Annotated[RigId | None, Query(description="only this rig")] = None,
    status_: Statuses = (),
    limit: Limit = 1000,
) -> Response:
    """Stored states of every track, ordered by capture time, filtered by time, rig, status, class
    (drones unless ``?class=``; each state's class as it was then) and world box. Follow ``next``
    (as ``?cursor=``) with the same filters for the following page."""
    query = HistoryQuery(start=times.start, end=times.end, rig_id=rig, statuses=status_ or None, region=box,
                         class_ids=classes)
    return _page(runtime, query, limit, after)


@router.get("/tracks/{track_id}/history", response_model=HistoryPage, responses=_ERRORS)
def track_history(
    runtime: Runtime,
    track_id: Annotated[int, Path(ge=1, le=INT64_MAX)],
    times: Annotated[TimeRange, Depends(time_range)],
    after: Annotated[Cursor | None, Depends(parse_cursor)],
    rig: Annotated[RigId | None, Query(description="rig id; needed when the id exists on several rigs")] = None,
    limit: Limit = 1000,
) -> Response:
    """Stored states of one track in capture-time order, whatever its class (the id chooses the
    track). 404 when the id was never seen (on ``rig``); 409 when it exists on several rigs and
    ``rig`` is not given."""
    rigs = set(runtime.history.rigs_with_track(track_id)) | {msg.rig_id for msg, _ in runtime.live.find(track_id)}
    if rig is not None:
        if rig not in rigs:
            raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"track {track_id} has no history on rig {rig!r}")
    elif not rigs:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"track {track_id} has no history")
    elif len(rigs) > 1:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"track {track_id} exists on rigs "
                            f"{', '.join(sorted(rigs))}: pass ?rig= to choose one")
    else:
        (rig,) = rigs
    query = HistoryQuery(start=times.start, end=times.end, rig_id=rig, track_id=track_id)
    return _page(runtime, query, limit, after)


@router.get("/history/export", responses={200: {"content": {"text/csv": {}, "application/x-ndjson": {}}}, **_ERRORS})
def export_history(
    runtime: Runtime,
    times: Annotated[TimeRange, Depends(time_range)],
    box: Annotated[Region | None, Depends(region)],
    classes: Classes,
    format: Annotated[Literal["csv", "jsonl"],
                      Query(description="CSV (one column per stored field, the class by name) or JSON Lines of "
                                        "TrackStatePublic")] = "csv",
    rig: Annotated[RigId | None, Query()] = None,
    track_id: Annotated[int | None, Query(ge=1, le=INT64_MAX)] = None,
    status_: Statuses = (),
    limit: Annotated[int | None, Query(ge=1, description="at most this many states; all when omitted")] = None,
) -> StreamingResponse:
    """Every matching state in capture-time order, streamed (no page cap); the filters of
    /api/v1/history, and ``track_id``."""
    query = HistoryQuery(start=times.start, end=times.end, rig_id=rig, track_id=track_id,
                         statuses=status_ or None, region=box, class_ids=classes)
    rows = runtime.history.iter_rows(query, limit=limit)
    # The first row opens the read: a store that does not answer is a 503 here, not a cut stream.
    first = next(rows, None)
    rows = itertools.chain(() if first is None else (first,), rows)
    if format == "csv":
        body, media = _csv_lines(rows), "text/csv"
    else:
        body, media = _jsonl_lines(rows), "application/x-ndjson"
    return StreamingResponse(body, media_type=media,
                             headers={"Content-Disposition": f'attachment; filename="swarmtrack-history.{format}"'})


#: The CSV export's header: the stored columns, the class by its name as everywhere in the API.
CSV_COLUMNS = tuple("class" if column == "class_id" else column for column in COLUMNS)


def _csv_lines(rows: Iterator[dict]) -> Iterator[str]:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for n, row in enumerate(rows, 1):
        writer.writerow(class_name(row[c]) if c == "class_id" else row[c] for c in COLUMNS)
        if n % 1000 == 0:  # hand the client chunks, not one line per write
            yield _drain(buffer)
    yield _drain(buffer)


def _jsonl_lines(rows: Iterator[dict]) -> Iterator[str]:
    lines = []
    for row in rows:
        lines.append(json.dumps(state_fields(row), separators=(",", ":")))
        if len(lines) == 1000:
            yield "\n".join(lines) + "\n"
            lines = []
    if lines:
        yield "\n".join(lines) + "\n"


def _drain(buffer: io.StringIO) -> str:
    text = buffer.getvalue()
    buffer.seek(0)
    buffer.truncate()
    return text

"""The data topics the recorder and the viewers read: a name, the key of a rig, the message model.

``frames`` (every worker's frames, ``keys.frames_any``), ``detections``, ``points``, ``tracks`` and
``truth``; the rig selector ``'*'`` (``ANY_RIG``) means every rig. Every topic but ``frames`` is a
JSON message (``JSON_TOPICS``); a frame's model, ``FrameHeader``, describes its attachment.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable

import zenoh

from swarmtrack_shared import keys, schemas

ANY_RIG = "*"

# topic name -> (key of a rig, message model whose JSON schema describes the JSON part)
_TOPICS: dict[str, tuple[Callable[[str], str], type[schemas.Message]]] = {
    "frames": (keys.frames_any, schemas.FrameHeader),
    "detections": (keys.detections, schemas.DetectionsMsg),
    "points": (keys.points, schemas.PointsMsg),
    "tracks": (keys.tracks, schemas.TracksMsg),
    "truth": (keys.truth, schemas.TruthMsg),
}
TOPICS: tuple[str, ...] = tuple(_TOPICS)
JSON_TOPICS = frozenset(t for t in _TOPICS if t != "frames")


def parse_topics(text: str | Iterable[str]) -> tuple[str, ...]:
    """``"tracks,points"`` or a list -> validated topic names, in the given order, no repeats."""
    names = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    unknown = [t for t in names if t not in _TOPICS]
    if unknown or not names:
        raise ValueError(f"unknown or no topics {unknown or names!r}; choose from {', '.join(TOPICS)}")
    return tuple(dict.fromkeys(names))


def topic_model(topic: str) -> type[schemas.Message]:
    """The message model of a topic (``tracks`` -> ``TracksMsg``)."""
    return _TOPICS[topic][1]


def json_schema(topic: str) -> bytes:
    """The JSON Schema of a topic's message model, as a ``jsonschema`` channel (a recording's, the
    Foxglove bridge's) declares it."""
    return json.dumps(topic_model(topic).model_json_schema()).encode()


def topic_key(topic: str, rig: str) -> str:
    """The key expression of a topic: one rig, or every rig with ``rig='*'``."""
    key_of_rig = _TOPICS[topic][0]
    return keys.any_rig(key_of_rig) if rig == ANY_RIG else key_of_rig(rig)


def topic_of_key(key: str) -> str:
    """The topic name of a concrete data key (``swarmtrack/v1/data/rig0/points`` -> ``points``)."""
    expr = zenoh.KeyExpr(key)
    for topic in TOPICS:
        if zenoh.KeyExpr(topic_key(topic, ANY_RIG)).includes(expr):
            return topic
    raise ValueError(f"{key!r} is not a recordable data key")

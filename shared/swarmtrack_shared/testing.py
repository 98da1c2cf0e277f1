"""Test helpers shipped with the library: a real zenoh router on a free loopback port."""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Iterator

from .bus import BusSettings, open_router, open_session, query_rig, wait_for
from .rig import StereoRig


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def local_router() -> Iterator[str]:
    """Run a zenoh router in this process on loopback; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    try:
        yield endpoint
    finally:
        router.close()


def client_settings(endpoint: str, **bus) -> BusSettings:
    """A client of ``endpoint``; ``bus``: other BusSettings fields."""
    return BusSettings(mode="client", connect=[endpoint], connect_timeout_ms=5000, **bus)


@contextlib.contextmanager
def client_session(endpoint: str, **bus):
    session = open_session(client_settings(endpoint, **bus))
    try:
        yield session
    finally:
        session.close()


def rig_replies(session, rig_id: str, timeout_s: float = 10.0) -> list[StereoRig]:
    """Every rig description one query for ``rig_id`` gets, asking again until one answers (a
    queryable just declared may not have reached the router yet); [] after ``timeout_s``."""
    replies: list[StereoRig] = []

    def ask() -> bool:
        replies.extend(StereoRig.model_validate_json(reply) for reply in query_rig(session, rig_id, 2.0))
        return bool(replies)

    wait_for(ask, timeout_s)
    return replies


def pid_alive(pid: int) -> bool:
    """Whether a process of this PID still exists (signal 0 checks without signalling)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True

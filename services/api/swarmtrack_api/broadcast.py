"""Fan-out of TracksMsg from the zenoh thread to WebSocket clients on the event loop.

The zenoh callback only schedules ``_publish`` on the loop (``call_soon_threadsafe``); each client
has a bounded queue on the loop, and a slow client loses its oldest updates (counted as
``stream.dropped``) instead of holding up the bus or the other clients.
"""

from __future__ import annotations

import asyncio
import logging

from swarmtrack_shared.bus import Counters
from swarmtrack_shared.schemas import TracksMsg

from .settings import StreamSettings

log = logging.getLogger("swarmtrack.api.stream")


class StreamClient:
    """One subscriber's queue and rig filter (``None``: every rig). Lives on the event loop."""

    def __init__(self, queue_size: int, rigs: frozenset[str] | None, counters: Counters) -> None:
        self.queue: asyncio.Queue[TracksMsg] = asyncio.Queue(maxsize=queue_size)
        self.rigs = rigs
        self._counters = counters

    def offer(self, message: TracksMsg) -> None:
        if self.rigs is not None and message.rig_id not in self.rigs:
            return
        if self.queue.full():
            self.queue.get_nowait()
            self._counters.inc("stream.dropped")
        self.queue.put_nowait(message)


class TracksBroadcast:
    def __init__(self, settings: StreamSettings, counters: Counters) -> None:
        self._settings = settings
        self._counters = counters
        self._loop: asyncio.AbstractEventLoop | None = None
        self._clients: set[StreamClient] = set()

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    @property
    def clients(self) -> int:
        return len(self._clients)

    def publish_threadsafe(self, message: TracksMsg) -> None:
        """Called from the zenoh thread. Reading the set's size off-loop is a benign race: a
        client that joins in between misses at most this one message."""
        if not self._clients or self._loop is None:
            return
        try:
            self._loop.call_soon_threadsafe(self._publish, message)
        except RuntimeError:  # the loop closed while the bus was shutting down
            pass

    def _publish(self, message: TracksMsg) -> None:
        for client in list(self._clients):
            client.offer(message)

    def subscribe(self, rigs: frozenset[str] | None) -> StreamClient | None:
        """A new client, or ``None`` when ``max_clients`` are already connected (event loop only)."""
        if len(self._clients) >= self._settings.max_clients:
            self._counters.inc("stream.refused")
            return None
        client = StreamClient(self._settings.client_queue, rigs, self._counters)
        self._clients.add(client)
        return client

    def unsubscribe(self, client: StreamClient) -> None:
        self._clients.discard(client)

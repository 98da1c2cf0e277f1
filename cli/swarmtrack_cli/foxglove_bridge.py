"""``swarmtrack foxglove``: the live bus in Foxglove, over foxglove-sdk's WebSocket server.

    swarmtrack foxglove [--port 8765] [--rig rig0] [--topics frames,detections,tracks,...] \\
        [--image-rate 10] [--router tcp/127.0.0.1:7447] [--host 127.0.0.1 | --host 0.0.0.0 --allow-remote]

Open Foxglove, "Open connection", ``ws://127.0.0.1:8765``. The channels are the ones a recording
holds (``mcap_io``, ``views``): each JSON data key as ``json`` with its JSON Schema, and the
Foxglove views (images, boxes, the tracks' 3D scene, the rig's transforms and calibrations).
The server binds 127.0.0.1 unless another host is given together with ``--allow-remote``.
Images are sent at most ``--image-rate`` times a second (JPEG encoding costs CPU; 0: every frame).

Clients of either subprotocol name connect: foxglove-sdk's server (0.30, the newest) accepts only
``foxglove.sdk.v1`` and answers 400 to ``foxglove.websocket.v1``, the only name that
``@foxglove/ws-protocol``, Lichtblick before late 2025 and older Foxglove Studio offer. Foxglove
says the two are the same protocol under two names, so the port a client reaches is a small
relay (``SubprotocolRelay``) that accepts both and passes every message, unchanged, to the SDK's
server on a loopback port of its own.
"""

from __future__ import annotations

import logging
import threading

import foxglove
import zenoh
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect
from websockets.sync.server import ServerConnection, serve

from swarmtrack_shared import schemas
from swarmtrack_shared.net import is_loopback

from .tap import BusTap
from .topics import ANY_RIG, JSON_TOPICS, json_schema, parse_topics, topic_key, topic_model
from .views import ViewBuilder, ViewMessage

log = logging.getLogger("swarmtrack.viewers")
DEFAULT_PORT = 8765
LIVE_TOPICS = ("frames", "detections", "points", "tracks")
SDK_SUBPROTOCOL = "foxglove.sdk.v1"  # the only one foxglove-sdk's server accepts
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"  # the ws-protocol spec's name, same protocol


def _pump(source, sink) -> None:
    """Every message of ``source`` to ``sink`` until either closes; then close ``sink`` too, so
    the other direction ends. A slow sink blocks here and the SDK's own lossy sending takes over."""
    try:
        for message in source:
            sink.send(message)
    except ConnectionClosed:
        pass
    finally:
        sink.close()


class SubprotocolRelay:
    """A WebSocket server on ``host:port`` that accepts both subprotocol names and relays each
    connection to foxglove-sdk's server at ``127.0.0.1:upstream_port`` (offering the SDK's name).
    Port 0 takes a free one (see ``.port``)."""

    def __init__(self, host: str, port: int, upstream_port: int) -> None:
        self._upstream_url = f"ws://127.0.0.1:{upstream_port}"
        # no compression, no size limit: as the SDK's own server, whose messages pass unchanged
        self._server = serve(self._relay, host, port, subprotocols=[SDK_SUBPROTOCOL, LEGACY_SUBPROTOCOL],
                             compression=None, max_size=None)
        self._thread = threading.Thread(target=self._server.serve_forever, name="foxglove-relay", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self._server.socket.getsockname()[1]

    def _relay(self, client: ServerConnection) -> None:
        with connect(self._upstream_url, subprotocols=[SDK_SUBPROTOCOL], compression=None, max_size=None,
                     proxy=None) as upstream:
            to_client = threading.Thread(target=_pump, args=(upstream, client), name="foxglove-relay-out", daemon=True)
            to_client.start()
            _pump(client, upstream)
            to_client.join()

    def stop(self) -> None:
        self._server.shutdown()
        self._thread.join()


class FoxgloveBridge:
    """Bus -> a foxglove-sdk WebSocket server (its own ``foxglove.Context``, so several bridges,
    or a test, can live in one process). ``port`` 0 takes a free one (see ``.port``)."""

    def __init__(self, session: zenoh.Session, rig: str = ANY_RIG, topics=LIVE_TOPICS, host: str = "127.0.0.1",
                 port: int = DEFAULT_PORT, allow_remote: bool = False, image_rate_hz: float = 10.0,
                 trail_length: int = 50) -> None:
        if not is_loopback(host) and not allow_remote:
            raise ValueError(f"refusing to serve Foxglove on {host!r}: beyond loopback needs allow_remote "
                             "(--allow-remote); anyone who reaches it sees the live data")
        self.topics = parse_topics(topics)
        self.session, self.rig, self.host, self._port = session, rig, host, port
        self.context = foxglove.Context()
        self.builder = ViewBuilder(trail_length=trail_length)
        self._channels: dict[tuple[str, str], foxglove.Channel] = {}
        self._server = None
        self._relay: SubprotocolRelay | None = None
        self.undecodable = 0
        self._tap = BusTap(session, self.topics, self._on_sample, rig=rig, on_rig=self.builder.set_rig,
                           frame_rate_hz=image_rate_hz)

    @property
    def port(self) -> int:
        return self._relay.port if self._relay is not None else self._port

    def start(self) -> "FoxgloveBridge":
        self._server = foxglove.start_server(name="swarmtrack", host="127.0.0.1", port=0, context=self.context)
        try:
            self._relay = SubprotocolRelay(self.host, self._port, self._server.port)
        except OSError:  # the port is taken: no SDK server left behind
            self._server.stop()
            self._server = None
            raise
        # one rig's channels are advertised up front (their schemas are known: a client sees
        # them at once); with every rig ('*'), each at its first message
        if self.rig != ANY_RIG:
            for topic in self.topics:
                if topic in JSON_TOPICS:
                    self._json_channel(topic, topic_key(topic, self.rig))
            for view_topic, schema in self.builder.view_channels(self.rig, self.topics):
                self._view_channel(ViewMessage(view_topic, schema, b""))
        self._tap.start()
        log.info("Foxglove bridge on ws://%s:%d (rig %s: %s)", self.host, self.port, self.rig, ",".join(self.topics))
        return self

    def __enter__(self) -> "FoxgloveBridge":
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    def _json_channel(self, topic: str, key: str) -> foxglove.Channel:
        ident = (key, "json")
        if ident not in self._channels:
            schema = foxglove.Schema(name=topic_model(topic).kind, encoding="jsonschema", data=json_schema(topic))
            self._channels[ident] = foxglove.Channel(key, schema=schema, message_encoding="json", context=self.context,
                                                     metadata={"topic": topic})
        return self._channels[ident]

    def _view_channel(self, view: ViewMessage) -> foxglove.Channel:
        ident = (view.topic, view.schema.name)
        if ident not in self._channels:
            self._channels[ident] = foxglove.Channel(view.topic, schema=view.schema, message_encoding=view.message_encoding,
                                                     context=self.context)
        return self._channels[ident]

    def _on_sample(self, topic: str, key: str, receive_ns: int, payload: bytes, attachment: bytes | None) -> None:
        if topic in JSON_TOPICS:
            try:
                schemas.decode(topic_model(topic), payload, attachment)
            except schemas.DecodeError:
                self.undecodable += 1  # Foxglove gets only what its schema describes
                return
            self._json_channel(topic, key).log(payload, log_time=receive_ns)
        for view in self.builder.views(topic, payload, attachment):
            self._view_channel(view).log(view.data, log_time=receive_ns)

    def stop(self) -> None:
        self._tap.stop()
        for channel in self._channels.values():
            channel.close()
        if self._relay is not None:
            self._relay.stop()
            self._relay = None
        if self._server is not None:
            self._server.stop()
            self._server = None

"""The viewer bridges read by clients and decoders this project did not write: npm packages
(``tests/interop``, installed by ``make setup-dev``) under node's test runner, against the real
bridges on a real zenoh router on loopback.

Skipped only where node is absent; with node but without ``tests/interop/node_modules`` they fail
(``make setup-dev`` installs it).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest
from swarmtrack_cli.topics import topic_key
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.testing import client_session
from test_viewers import RIG, tracks_msg

INTEROP = Path(__file__).resolve().parents[1] / "interop"


def node_test(script: str, timeout_s: float = 20.0, **env: str) -> None:
    """Run ``tests/interop/<script>`` under ``node --test`` with ``env`` added; fail with its output."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the independent npm clients cannot run")
    assert (INTEROP / "node_modules").is_dir(), "tests/interop/node_modules is missing: run `make setup-dev`"
    result = subprocess.run([node, "--test", script], cwd=INTEROP, env={**os.environ, **env},
                            capture_output=True, text=True, timeout=timeout_s)
    assert result.returncode == 0, result.stdout + result.stderr


def keep_publishing(session, key: str, payload: bytes, attachment: bytes, stop: threading.Event) -> threading.Thread:
    """Put the same sample on ``key`` every 50 ms until ``stop``: a client that connects at any
    time gets one."""
    publisher = session.declare_publisher(key)

    def loop() -> None:
        while not stop.wait(0.05):
            publisher.put(payload, attachment=attachment)
        publisher.undeclare()

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    return thread


def test_ws_protocol_client_offering_only_the_old_subprotocol_gets_tracks(router_endpoint):
    """``@foxglove/ws-protocol``'s FoxgloveClient offers only ``foxglove.websocket.v1``;
    foxglove-sdk's server alone answered it with HTTP 400."""
    from swarmtrack_cli.foxglove_bridge import FoxgloveBridge

    payload, attachment = schemas.encode(tracks_msg(4))
    stop = threading.Event()
    with client_session(router_endpoint) as producer, client_session(router_endpoint) as session:
        with FoxgloveBridge(session, rig=RIG, port=0) as bridge:
            publishing = keep_publishing(producer, keys.tracks(RIG), payload, attachment, stop)
            try:
                node_test("foxglove_client.test.mjs", SWARMTRACK_FOXGLOVE_URL=f"ws://127.0.0.1:{bridge.port}",
                          SWARMTRACK_TRACKS_TOPIC=topic_key("tracks", RIG),
                          SWARMTRACK_SCENE_TOPIC=f"/swarmtrack/{RIG}/tracks/scene",
                          SWARMTRACK_TRACKS_JSON=payload.decode())
            finally:
                stop.set()
                publishing.join(5)


def test_ros2_samples_decode_with_foxglove_rosmsg2_serialization(router_endpoint, tmp_path):
    """What a ROS 2 node on rmw_zenoh gets, read by ``@foxglove/rosmsg2-serialization`` with the
    Jazzy message definitions of ``@foxglove/rosmsg-msgs-common``: MarkerArray and PoseArray equal
    to the tracks; each attachment's gid is XXH3-128 of its publisher's token as ``hash-wasm``
    computes it (another implementation than the bridge's)."""
    from swarmtrack_cli.ros2_bridge import Ros2Bridge

    messages = [tracks_msg(0), tracks_msg(1, n=2)]
    samples: list[dict] = []
    with client_session(router_endpoint) as producer, client_session(router_endpoint) as ros_side:
        sub = ros_side.declare_subscriber("0/swarmtrack/**", lambda s: samples.append({
            "key": str(s.key_expr), "payload": base64.b64encode(s.payload.to_bytes()).decode(),
            "attachment": base64.b64encode(s.attachment.to_bytes()).decode()}))
        with client_session(router_endpoint) as bridge_session, Ros2Bridge(bridge_session, rig=RIG):
            tokens = set()
            wait_for(lambda: bool(tokens.update(str(r.ok.key_expr) for r in ros_side.liveliness().get("@ros2_lv/0/**")
                                                if r.ok is not None)) or len(tokens) >= 3, 5.0)
            time.sleep(0.3)
            for msg in messages:
                producer.put(keys.tracks(RIG), *schemas.encode(msg)[:1], attachment=schemas.encode(msg)[1])
            assert wait_for(lambda: len(samples) >= 4, 5.0)
        sub.undeclare()
    bus = [json.loads(schemas.encode(msg)[0]) for msg in messages]
    (tmp_path / "ros2.json").write_text(json.dumps({"tokens": sorted(tokens), "samples": samples, "tracks": bus}))
    node_test("ros2_decode.test.mjs", SWARMTRACK_ROS2_CAPTURE=str(tmp_path / "ros2.json"))

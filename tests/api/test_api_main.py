"""``python -m swarmtrack_api`` as a real process: serves HTTP, stops cleanly on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.testing import free_port

from swarmtrack_api.store_sqlite import SqliteHistory


def _env(**values: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SWARMTRACK_")}
    env.update(values)
    return env


def _get(url: str) -> httpx.Response | None:
    try:
        return httpx.get(url, timeout=1.0)
    except httpx.HTTPError:
        return None


def test_serves_then_flushes_and_exits_on_sigterm(router_endpoint, publisher, make_track, make_tracks_msg, tmp_path):
    """The real server serves tracks and streams them over WebSocket; on SIGTERM it closes the
    stream, writes the rows still pending and exits (the zenoh session closes, so the
    interpreter does not hang)."""
    port, db_path = free_port(), tmp_path / "history.sqlite3"
    env = _env(SWARMTRACK_API_PORT=str(port), SWARMTRACK_API_DB_PATH=str(db_path),
               SWARMTRACK_API_BUS__CONNECT=f'["{router_endpoint}"]',
               SWARMTRACK_API_WRITER__FLUSH_INTERVAL_S="60")  # nothing flushes before the signal
    proc = subprocess.Popen([sys.executable, "-m", "swarmtrack_api"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{port}"
    try:
        assert wait_for(lambda: (r := _get(f"{base}/health")) is not None and r.status_code == 200, 20.0, 0.1)
        publisher.wait_matched("rig0")
        with connect(f"ws://127.0.0.1:{port}/api/v1/stream", open_timeout=5) as stream:
            assert wait_for(lambda: "swarmtrack_api_stream_clients 1.0" in _get(f"{base}/metrics").text, 15.0)
            for seq in range(3):
                publisher.publish(make_tracks_msg("rig0", seq, 50.0 + seq, [make_track(1), make_track(2)]))
            streamed = [json.loads(stream.recv(timeout=5))["seq"] for _ in range(3)]
            assert _get(f"{base}/api/v1/tracks").json()["count"] == 2
            assert _get(f"{base}/health").json()["db_rows"] == 0
            proc.send_signal(signal.SIGTERM)  # with the stream client still connected
            output, _ = proc.communicate(timeout=20)
            with pytest.raises(ConnectionClosed) as closed:
                stream.recv(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    # uvicorn re-raises the signal after its graceful shutdown, so "killed by SIGTERM" is clean too.
    assert proc.returncode in (0, -signal.SIGTERM), output
    assert "Application shutdown complete" in output and "Traceback" not in output, output
    assert SqliteHistory(db_path).count() == 6, output
    assert streamed == [0, 1, 2]
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1012  # "service restart"


def test_bad_setting_exits_2_naming_the_variable(tmp_path):
    """A wrong environment value stops the process before it binds, with the variable named."""
    proc = subprocess.run([sys.executable, "-m", "swarmtrack_api"], env=_env(SWARMTRACK_API_PORT="abc"),
                          capture_output=True, text=True, timeout=30, cwd=tmp_path)
    assert proc.returncode == 2 and "SWARMTRACK_API_PORT" in proc.stderr

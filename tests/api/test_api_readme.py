"""The API page's examples (docs/api.md, once the README's "Using the API") run as written against
a live API fed by real TracksMsg over zenoh, with only the address replaced by the test server's,
and print what they promise.

Guards issue 15: the WebSocket example read ``update["tracks"]`` (KeyError) while the messages
carry ``data``.
"""

from __future__ import annotations

import json
import os
import re
import signal
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session, client_settings, local_router

from swarmtrack_api.settings import ApiSettings

pytestmark = pytest.mark.timeout(120)
API_PAGE = Path(__file__).resolve().parents[2] / "docs" / "api.md"
DOC_ADDRESS = "127.0.0.1:8000"


def using_the_api() -> str:
    """The page as written (its OpenAPI reference is added at build time, in place of one comment line)."""
    return API_PAGE.read_text(encoding="utf-8")


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", using_the_api(), re.DOTALL)


def curl_lines() -> list[str]:
    return re.findall(r"`(curl [^`]+)`", using_the_api())


@pytest.fixture(scope="module")
def live(tmp_path_factory, serve, tracks_publisher, feed_tracks):
    """(address host:port, router endpoint) of the API on a real router, rig0 tracks at 50 Hz."""
    with local_router() as endpoint:
        settings = build_settings(ApiSettings, environ={}, bus=client_settings(endpoint),
                                  db_path=tmp_path_factory.mktemp("readme") / "history.sqlite3",
                                  writer={"flush_interval_s": 0.05})
        with serve(settings) as base, client_session(endpoint) as session:
            with feed_tracks(tracks_publisher(session), "rig0", tracks=3, period_s=0.02):
                time.sleep(0.5)  # some history for the export example
                yield base.removeprefix("http://"), endpoint


def test_the_section_has_the_examples():
    blocks, curls = python_blocks(), curl_lines()
    assert len(blocks) == 2 and any("websockets.connect" in b for b in blocks)
    assert any("/stream/sse" in c and " -sN " in f" {c} " for c in curls)
    assert any("/history/export" in c for c in curls)


def test_websocket_example_prints_updates(live):
    """The WebSocket example stops by itself after five updates, each line 'seq [(id, position)...]'."""
    address, _ = live
    (block,) = [b for b in python_blocks() if "websockets.connect" in b]
    out = subprocess.run([sys.executable, "-c", block.replace(DOC_ADDRESS, address)], capture_output=True,
                         text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 5
    seqs = [int(line.split(" ", 1)[0]) for line in lines]
    assert seqs == sorted(seqs) and len(set(seqs)) == 5
    assert all(re.fullmatch(r"\d+ \[\(1, \[.*\]\), \(2, \[.*\]\), \(3, \[.*\]\)\]", line) for line in lines), lines


def test_zenoh_example_prints_messages(live):
    """The bus example (its router address made the test router's) prints 'seq count' per
    TracksMsg until Enter."""
    _, endpoint = live
    (block,) = [b for b in python_blocks() if "declare_subscriber" in b]
    code = block.replace("BusSettings()", f"BusSettings(connect=[{endpoint!r}])")
    process = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline() == "press Enter to stop\n"
        lines = [process.stdout.readline() for _ in range(3)]
        process.stdin.write("\n")
        process.stdin.flush()
        assert process.wait(15) == 0, process.stderr.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert all(re.fullmatch(r"\d+ 3\n", line) for line in lines), lines


@pytest.mark.skipif(shutil.which("curl") is None, reason="curl is not installed")
def test_curl_examples(live):
    """Each curl line runs in a shell: the export prints JSON Lines of history (``| head``: ten),
    the event stream prints ``data:`` events of rig0's confirmed tracks as they arrive."""
    address, _ = live
    for line in curl_lines():
        command = line.replace(DOC_ADDRESS, address)
        process = subprocess.Popen(["bash", "-c", command], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, start_new_session=True)
        try:
            # The event stream never ends: read a few events, then stop it (the page's Ctrl-C).
            lines = [process.stdout.readline() for _ in range(10 if "/stream/sse" not in line else 6)]
        finally:
            os.killpg(process.pid, signal.SIGKILL)  # the group this test started: bash, curl, head
            process.wait(10)
        if "/stream/sse" in line:
            events = [json.loads(e.removeprefix("data: ")) for e in lines if e.startswith("data: ")]
            assert len(events) >= 3, lines
            assert all(e["rig_id"] == "rig0" and e["count"] == 3 for e in events)
            assert all(t["status"] == "confirmed" for e in events for t in e["data"])
        else:
            rows = [json.loads(row) for row in lines]
            assert len(rows) == 10 and all(row["rig_id"] == "rig0" for row in rows), lines

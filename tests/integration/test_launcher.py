"""`swarmtrack up`: the one-command local deployment starts everything, serves tracks, stops cleanly."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import httpx
import pytest

from swarmtrack_shared.testing import free_port

pytestmark = pytest.mark.integration


def launch(tmp_path, *extra: str) -> tuple[subprocess.Popen, int]:
    api_port = free_port()
    cmd = [sys.executable, "-m", "swarmtrack_cli.launcher", "up", "--router", f"tcp/127.0.0.1:{free_port()}",
           "--api-port", str(api_port), "--db", str(tmp_path / "history.sqlite3"), *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    return proc, api_port


def read_until(proc: subprocess.Popen, pattern: str, timeout_s: float) -> str:
    seen, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if re.search(pattern, line):
            return "".join(seen)
    raise AssertionError(f"{pattern!r} not printed:\n{''.join(seen)[-3000:]}")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_up_serves_tracks_and_stops_every_child_on_sigterm(tmp_path):
    proc, api_port = launch(tmp_path, "--speed", "0.5")
    try:
        out = read_until(proc, r"swarmtrack is up: API at http://127\.0\.0\.1:\d+", 90)
        children = [int(pid) for pid in re.findall(r"started \S+ \(pid (\d+)\)", out)]
        assert len(children) == 5  # api, tracker, triangulator, detector, camera
        url = f"http://127.0.0.1:{api_port}/api/v1/tracks"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            tracks = httpx.get(url, timeout=5).json()["data"]
            if sum(t["status"] == "confirmed" for t in tracks) >= 8:
                break
            time.sleep(1)
        else:
            raise AssertionError(f"no confirmed swarm at {url}")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        assert not [pid for pid in children if alive(pid)], "a child outlived the launcher"
        # The tracker's id ledger (default --state-dir in the working directory) is above every id.
        ledger = json.loads((tmp_path / "swarmtrack-state" / "tracker-ids-rig0.json").read_text())
        assert ledger["next_free_id"] > max(t["id"] for t in tracks)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_up_with_max_frames_finishes_by_itself(tmp_path):
    proc, _ = launch(tmp_path, "--max-frames", "40", "--speed", "0.5")
    try:
        assert proc.wait(timeout=120) == 0, proc.stdout.read()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()

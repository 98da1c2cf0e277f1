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

from swarmtrack_cli.launcher import default_detectors
from swarmtrack_shared.testing import free_port, pid_alive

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


def shutdown(proc: subprocess.Popen, state_dir) -> None:
    """After a failure: SIGTERM the launcher (it stops its children), then kill what is left by PID.
    A SIGKILLed launcher cannot stop its children, so never kill it first."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    try:
        children = json.loads((state_dir / "launcher.json").read_text())["children"].values()
    except (OSError, ValueError):
        return
    for child in children:
        if child["pid"] and pid_alive(child["pid"]):
            os.kill(child["pid"], signal.SIGKILL)


def test_up_serves_tracks_and_stops_every_child_on_sigterm(tmp_path):
    proc, api_port = launch(tmp_path, "--speed", "0.5")
    try:
        out = read_until(proc, r"swarmtrack is up: API at http://127\.0\.0\.1:\d+", 90)
        children = [int(pid) for pid in re.findall(r"started \S+ \(pid (\d+)\)", out)]
        assert len(children) == 4 + default_detectors()  # api, tracker, triangulator, camera, the detectors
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
        assert not [pid for pid in children if pid_alive(pid)], "a child outlived the launcher"
        # The tracker's id ledger (default --state-dir in the working directory) is above every id.
        ledger = json.loads((tmp_path / "swarmtrack-state" / "tracker-ids-rig0.json").read_text())
        assert ledger["next_free_id"] > max(t["id"] for t in tracks)
    finally:
        shutdown(proc, tmp_path / "swarmtrack-state")


def test_up_with_max_frames_finishes_by_itself(tmp_path):
    proc, _ = launch(tmp_path, "--max-frames", "40", "--speed", "0.5")
    try:
        assert proc.wait(timeout=120) == 0, proc.stdout.read()[-3000:]
    finally:
        shutdown(proc, tmp_path / "swarmtrack-state")


class Output:
    """Drains a process's stdout in a thread (children log there too: an unread pipe would block them)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        import threading

        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._drain, args=(proc,), daemon=True)
        self._thread.start()

    def _drain(self, proc) -> None:
        for line in proc.stdout:
            self.lines.append(line)

    def text(self) -> str:
        return "".join(self.lines)

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            match = re.search(pattern, self.text())
            if match:
                return match
            time.sleep(0.1)
        raise AssertionError(f"{pattern!r} not printed:\n{self.text()[-4000:]}")


def test_up_restarts_a_killed_stage_and_tracks_flow_again(tmp_path):
    """Guards the supervision: kill -9 of one stage used to stop the whole system."""
    proc, api_port = launch(tmp_path, "--speed", "0.5", "--backend", "classical")
    out = Output(proc)
    try:
        out.wait_for(r"swarmtrack is up", 90)
        state = json.loads((tmp_path / "swarmtrack-state" / "launcher.json").read_text())
        pids = {name: child["pid"] for name, child in state["children"].items()}
        workers = {f"detector-{i}" for i in range(default_detectors())}  # two on a machine with two cores
        assert set(pids) == {"api", "tracker", "triangulator", "camera"} | workers
        api = f"http://127.0.0.1:{api_port}"

        def confirmed() -> list[dict]:
            return [t for t in httpx.get(f"{api}/api/v1/tracks", timeout=5).json()["data"]
                    if t["status"] == "confirmed"]

        deadline = time.monotonic() + 60
        while len(confirmed()) < 8:
            assert time.monotonic() < deadline, "no confirmed swarm before the kill"
            time.sleep(0.5)
        at_kill = confirmed()
        seq_at_kill = max(t["seq"] for t in at_kill)
        os.kill(pids["tracker"], signal.SIGKILL)
        killed_at = time.monotonic()
        new_pid = int(out.wait_for(r"restarted tracker \(pid (\d+), restart 1\)", 15).group(1))
        assert new_pid != pids["tracker"]
        # At once by its warm standby when one waits by then, else a cold start after the first backoff.
        assert re.search(r"tracker exited with status -9; (its warm standby takes over now|restarting it in 0\.5 s) "
                         r"\(restart 1\)", out.text())
        # Tracks of the new tracker reach the API: measured, confirmed, of frames after the kill (the
        # old tracker is gone). It takes the old tracks over from its snapshot with their ids, so no
        # new id is waited for: in a slow swarm a lost track is kept while its prediction holds, and
        # births can be rare (ids that go on after the ledger's: tests/tracker/test_tracker_ids.py).
        deadline = time.monotonic() + 45
        while not [t for t in confirmed() if not t["predicted"] and t["seq"] > seq_at_kill]:
            assert time.monotonic() < deadline, "no measured confirmed tracks after the restart"
            time.sleep(0.25)
        print(f"tracks of the restarted tracker at the API {time.monotonic() - killed_at:.1f} s after kill -9")
        services = httpx.get(f"{api}/api/v1/services", timeout=5).json()["data"]
        deadline = time.monotonic() + 15
        while not [s for s in services if s["service"] == "tracker" and s["up"] and s["counters"].get("restarts") == 1]:
            assert time.monotonic() < deadline, f"no tracker reporting restarts=1: {services}"
            time.sleep(0.5)
            services = httpx.get(f"{api}/api/v1/services", timeout=5).json()["data"]
        metrics = httpx.get(f"{api}/metrics", timeout=5).text
        assert re.search(r'swarmtrack_service_events_total\{counter="restarts",[^}]*service="tracker"\} 1(\.0)?$', metrics, re.M)
        for name, pid in pids.items():  # the others untouched
            if name != "tracker":
                assert pid_alive(pid), f"{name} (pid {pid}) did not survive the tracker's restart"
        state = json.loads((tmp_path / "swarmtrack-state" / "launcher.json").read_text())
        assert state["children"]["tracker"] == {"pid": new_pid, "restarts": 1, "state": "running"}
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        assert not [pid for pid in [*pids.values(), new_pid] if pid_alive(pid)], "a child outlived the launcher"
    finally:
        shutdown(proc, tmp_path / "swarmtrack-state")

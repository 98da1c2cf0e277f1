"""The launcher's restart policy and supervisor, on a fake clock and fake processes."""

import json
import logging

import pytest

from swarmtrack_cli.supervision import RESTARTS_ENV, RestartPolicy, Supervisor


def test_backoff_doubles_from_half_a_second_up_to_thirty():
    policy = RestartPolicy(max_crashes=100)
    delays, now = [], 0.0
    for _ in range(9):
        decision = policy.on_exit(now, started_at=now - 1.0)
        delays.append(decision.delay_s)
        now += 61.0  # far apart: never a crash loop, but never healthy for 60 s either
    assert delays == [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 30.0, 30.0, 30.0]
    assert policy.restarts == 9


def test_backoff_resets_after_sixty_seconds_of_health():
    policy = RestartPolicy()
    assert policy.on_exit(10.0, started_at=9.0).delay_s == 0.5
    assert policy.on_exit(12.0, started_at=10.5).delay_s == 1.0
    assert policy.on_exit(14.0, started_at=13.0).delay_s == 2.0
    # Ran 60 s before this exit: a fresh failure, not the fourth of a loop.
    decision = policy.on_exit(80.0, started_at=20.0)
    assert decision.restart and decision.delay_s == 0.5 and decision.restarts == 4


def test_five_exits_within_sixty_seconds_give_up():
    policy = RestartPolicy()
    outcomes = [policy.on_exit(t, started_at=t - 0.1) for t in (0.0, 1.0, 3.0, 7.0)]
    assert all(o.restart for o in outcomes)
    fifth = policy.on_exit(15.0, started_at=14.0)
    assert not fifth.restart and "5 times within 60 s" in fifth.reason
    assert fifth.restarts == 4


def test_exits_older_than_the_window_do_not_count():
    policy = RestartPolicy()
    for t in (0.0, 10.0, 20.0, 30.0):
        assert policy.on_exit(t, started_at=t - 1).restart
    assert policy.on_exit(70.5, started_at=69.0).restart  # the exit at 0 s has left the window


def test_policy_validates_its_parameters():
    with pytest.raises(ValueError):
        RestartPolicy(initial_s=0)
    with pytest.raises(ValueError):
        RestartPolicy(initial_s=40, max_s=30)


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class FakeChild:
    """A ServiceProcess stand-in: ``crash(status)`` makes it exit."""

    _pids = iter(range(1000, 2000))

    def __init__(self, name: str) -> None:
        self.name, self.env, self.process, self.pid, self.returncode = name, {}, None, None, None
        self.starts: list[dict] = []

    def start(self):
        self.process, self.pid, self.returncode = object(), next(self._pids), None
        self.starts.append(dict(self.env))
        return self

    def running(self) -> bool:
        return self.process is not None and self.returncode is None

    def crash(self, status: int = -9) -> None:
        self.returncode = status

    def wait(self, timeout_s: float) -> int:
        return self.returncode


def make(tmp_path, *names):
    clock, children = FakeClock(), [FakeChild(n) for n in names]
    sup = Supervisor(children, logging.getLogger("test"), clock=clock, state_file=tmp_path / "launcher.json")
    sup.start_all()
    return clock, children, sup


def test_supervisor_restarts_an_exited_child_after_its_backoff_and_counts_it(tmp_path, caplog):
    clock, (tracker, api), sup = make(tmp_path, "tracker", "api")
    first_pid = tracker.pid
    tracker.crash(-9)
    clock.now += 0.1
    assert sup.poll() is None
    assert "tracker exited with status -9; restarting it in 0.5 s (restart 1)" in caplog.text
    assert not tracker.running() and len(tracker.starts) == 1
    clock.now += 0.3
    sup.poll()
    assert len(tracker.starts) == 1  # backoff not over yet
    clock.now += 0.3
    sup.poll()
    assert tracker.running() and tracker.pid != first_pid
    assert [s[RESTARTS_ENV] for s in tracker.starts] == ["0", "1"]
    assert len(api.starts) == 1  # the others untouched
    state = json.loads((tmp_path / "launcher.json").read_text())
    assert state["children"]["tracker"] == {"pid": tracker.pid, "restarts": 1, "state": "running"}


def test_supervisor_gives_up_on_a_crash_loop_and_the_others_go_on(tmp_path, caplog):
    clock, (detector, camera), sup = make(tmp_path, "detector-0", "camera")
    for _ in range(4):
        detector.crash(1)
        sup.poll()
        clock.now += 5.0
        sup.poll()
        assert detector.running()
    detector.crash(1)
    clock.now += 1.0
    assert sup.poll() is None
    assert sup.given_up == {"detector-0"}
    assert "not restarting it again" in caplog.text
    clock.now += 60.0
    assert sup.poll() is None and not detector.running() and camera.running()
    assert json.loads((tmp_path / "launcher.json").read_text())["children"]["detector-0"]["state"] == "given_up"


def test_supervisor_stops_when_the_camera_finishes_or_a_config_is_wrong(tmp_path):
    _, (camera, tracker), sup = make(tmp_path, "camera", "tracker")
    camera.crash(0)
    assert sup.poll() == "finished"
    _, (camera, tracker), sup = make(tmp_path, "camera", "tracker")
    tracker.crash(2)
    assert sup.poll() == "config"


def test_a_wedged_work_loop_ends_its_process_for_the_supervisor_to_restart():
    """The watchdog (SWARMTRACK_WATCHDOG_S) turns a hang, which no restart policy sees, into an exit."""
    import subprocess
    import sys

    code = ("import time\nfrom swarmtrack_shared.service import Heartbeat\n"
            "hb = Heartbeat.from_env()\nfor _ in range(5):\n    hb.beat(); time.sleep(0.1)\n"
            "time.sleep(10)  # wedged\n")
    env = {"SWARMTRACK_WATCHDOG_S": "0.5", "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=20)
    assert done.returncode == 70 and "work loop silent" in done.stderr

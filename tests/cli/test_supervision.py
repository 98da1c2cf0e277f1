"""The launcher's restart policy and supervisor: its steps on a fake clock and fake processes,
its loop on real ones."""

import json
import logging
import os
import signal
import threading
import time

import pytest

from swarmtrack_cli.processes import ServiceProcess, stop_all
from swarmtrack_cli.supervision import RestartPolicy, Supervisor, supervise
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.service import RESTARTS_ENV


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


class FakeSpare:
    def __init__(self, pid: int) -> None:
        self.pid, self.alive = pid, True


class FakeChild:
    """A ServiceProcess stand-in: ``crash(status)`` makes it exit; with ``standby`` it keeps
    spares as ServiceProcess does (``spare.alive = False``: the spare died)."""

    _pids = iter(range(1000, 2000))

    def __init__(self, name: str, standby: bool = False) -> None:
        self.name, self.env, self.process, self.pid, self.returncode = name, {}, None, None, None
        self.on_exit = None  # the supervisor's wake-up
        self.starts: list[dict] = []
        self.standby, self.spare, self.spare_failures, self.from_spare = standby, None, 0, False
        self.spares_started = 0

    def start(self):
        spare, self.spare = self.spare, None
        self.from_spare = spare is not None and spare.alive
        self.process, self.pid, self.returncode = object(), spare.pid if self.from_spare else next(self._pids), None
        self.starts.append(dict(self.env))
        return self

    def start_spare(self) -> None:
        self.spare = FakeSpare(next(self._pids))
        self.spares_started += 1

    def spare_waiting(self) -> bool:
        if self.spare is not None and not self.spare.alive:
            self.spare, self.spare_failures = None, self.spare_failures + 1
        return self.spare is not None

    def stop_spare(self) -> None:
        self.spare = None

    def running(self) -> bool:
        return self.process is not None and self.returncode is None

    def crash(self, status: int = -9) -> None:
        self.returncode = status
        self.on_exit()


def make(tmp_path, *names, standby=False):
    clock, children = FakeClock(), [FakeChild(n, standby) for n in names]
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


def test_a_warm_standby_replaces_the_first_exit_at_once_and_a_new_one_follows(tmp_path, caplog):
    clock, (tracker, api), sup = make(tmp_path, "tracker", "api", standby=True)
    sup.poll()
    assert tracker.spare is None  # not before the stage has run spare_after_s (5 s)
    clock.now += 5.0
    sup.poll()
    assert tracker.spare is not None and api.spare is None  # one at a time, 2 s apart
    clock.now += 2.0
    sup.poll()
    assert api.spare is not None
    state = json.loads((tmp_path / "launcher.json").read_text())
    assert state["standbys"] == {"tracker": tracker.spare.pid, "api": api.spare.pid}
    spare_pid = tracker.spare.pid
    tracker.crash(-9)
    sup.poll()  # no backoff wait: the spare takes over in the same poll
    assert tracker.running() and tracker.pid == spare_pid and tracker.from_spare
    assert [s[RESTARTS_ENV] for s in tracker.starts] == ["0", "1"]
    assert "tracker exited with status -9; its warm standby takes over now (restart 1)" in caplog.text
    assert f"restarted tracker (pid {spare_pid}, restart 1) from its warm standby" in caplog.text
    assert json.loads((tmp_path / "launcher.json").read_text())["children"]["tracker"] == {
        "pid": spare_pid, "restarts": 1, "state": "running"}
    clock.now += 4.9
    sup.poll()
    assert tracker.spare is None  # the new live process has not run 5 s yet
    clock.now += 0.1
    sup.poll()
    assert tracker.spare is not None and tracker.spares_started == 2


def test_a_crash_loop_with_standbys_still_backs_off_and_gives_up(tmp_path, caplog):
    clock, (detector,), sup = make(tmp_path, "detector-0", standby=True)
    clock.now += 5.0
    sup.poll()
    assert detector.spare is not None
    detector.crash(1)
    sup.poll()
    assert detector.running() and detector.from_spare  # the first exit: at once
    for delay in (1.0, 2.0, 4.0):  # the loop's later exits: backoff, no new spare (each dies within 5 s)
        clock.now += 0.5
        detector.crash(1)
        sup.poll()
        assert not detector.running()
        assert f"restarting it in {delay:.1f} s" in caplog.text
        clock.now += delay
        sup.poll()
        assert detector.running() and not detector.from_spare and detector.spare is None
    clock.now += 0.5
    detector.crash(1)
    sup.poll()
    assert sup.given_up == {"detector-0"} and detector.spares_started == 1


def test_a_dead_spare_means_a_cold_restart_and_repeated_deaths_stop_the_spares(tmp_path):
    clock, (camera,), sup = make(tmp_path, "camera", standby=True)
    for _ in range(Supervisor.MAX_SPARE_FAILURES):
        clock.now += 5.0
        sup.poll()
        assert camera.spare is not None
        camera.spare.alive = False
    camera.crash(-9)
    sup.poll()
    assert not camera.running() and camera.spare_failures == Supervisor.MAX_SPARE_FAILURES
    clock.now += 0.5
    sup.poll()
    assert camera.running() and not camera.from_spare
    clock.now += 60.0
    sup.poll()
    assert camera.spare is None and camera.spares_started == Supervisor.MAX_SPARE_FAILURES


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


def test_a_real_spare_waits_then_goes_with_the_current_environment(tmp_path):
    """The standby protocol over a real pipe: the spare prepares, blocks until the go line, and
    takes the environment the supervisor has then (the restart count); an unneeded one exits."""
    code = ("import logging, os\nfrom swarmtrack_shared.service import await_go\n"
            "logging.basicConfig(level='INFO')\nprint('prepared', flush=True)\n"
            "if await_go(logging.getLogger('t')):\n    print('live with restarts', os.environ['SWARMTRACK_RESTARTS'])\n")
    child = ServiceProcess("svc", "", {RESTARTS_ENV: "0"}, tmp_path / "svc.log", argv=["-c", code], standby=True)
    child.start_spare()
    assert wait_for(lambda: "waiting for the supervisor's go" in child.output(), 30, 0.05), child.output()
    time.sleep(0.3)
    assert child.spare_waiting() and "live with" not in child.output()  # waits, does not run
    spare_pid = child.spare.pid
    child.env[RESTARTS_ENV] = "1"
    child.start()
    assert child.from_spare and child.pid == spare_pid and child.spare is None
    assert child.wait(30) == 0 and "live with restarts 1" in child.output()
    child.start_spare()
    unneeded = child.spare
    child.spare.stdin.close()  # as when its supervisor dies: the spare exits by itself, unused
    assert unneeded.wait(30) == 0
    assert not child.spare_waiting() and child.spare_failures == 1
    assert child.output().count("live with") == 1
    child.start_spare()
    spare = child.spare
    child.stop()  # stopping a child stops its spare too
    assert child.spare is None and spare.poll() is not None


def sleeper(name: str) -> ServiceProcess:
    return ServiceProcess(name, "", {}, argv=["-c", "import time; time.sleep(60)"])


def exits(name: str, status: int) -> ServiceProcess:
    return ServiceProcess(name, "", {}, argv=["-c", f"import sys; sys.exit({status})"])


class CountingSupervisor(Supervisor):
    polls = 0

    def poll(self):
        self.polls += 1
        return super().poll()


def test_the_loop_sleeps_until_a_process_exits_then_keeps_the_backoff(caplog):
    """Guards the wait on exits: the loop used to poll every 0.1 s, and each poll's wait added to a
    recovery. Now it runs only when a process exits or a backoff ends."""
    children = [sleeper("tracker"), sleeper("api")]
    sup = CountingSupervisor(children, logging.getLogger("test"))
    sup.start_all()
    loop = threading.Thread(target=sup.run, name="supervisor")
    loop.start()
    try:
        time.sleep(0.2)
        idle = sup.polls
        time.sleep(1.0)
        assert sup.polls == idle  # nothing exited, nothing due: it sleeps
        tracker, old_pid = children[0], children[0].pid
        killed = time.time()
        os.kill(old_pid, signal.SIGKILL)  # our own child, by PID
        assert wait_for(lambda: tracker.pid != old_pid, 10, 0.01)
        restarted = time.time()
        noticed = next(r.created for r in caplog.records if "tracker exited with status -9" in r.getMessage())
        assert noticed - killed < 0.25, f"the exit was seen {noticed - killed:.3f} s after the kill"
        assert restarted - noticed >= 0.5  # the first backoff, as before
        assert sup.polls <= idle + 3 and children[1].pid is not None and children[1].running()
    finally:
        sup.stop()
        loop.join(10)
        stop_all(children)
    assert not loop.is_alive()


@pytest.fixture
def own_signals():
    """supervise() takes SIGINT and SIGTERM, as the launcher's main thread does: give them back."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for signum, handler in saved.items():
        signal.signal(signum, handler)


def test_supervise_stops_every_child_on_sigterm(tmp_path, own_signals):
    children = [sleeper("tracker"), sleeper("api")]
    state = tmp_path / "launcher.json"

    def terminate_us() -> None:  # once supervise has its handlers and its children (state written)
        if wait_for(lambda: state.exists() and len(json.loads(state.read_text())["children"]) == 2, 30, 0.05):
            os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=terminate_us, daemon=True).start()
    assert supervise(children, logging.getLogger("test"), state_file=str(state)) == 0
    assert [c.returncode for c in children] == [-signal.SIGTERM] * 2


def test_supervise_ends_on_a_configuration_error_or_the_camera_s_last_frame(tmp_path, own_signals):
    log, state = logging.getLogger("test"), str(tmp_path / "launcher.json")
    others = [sleeper("api")]
    assert supervise([*others, exits("tracker", 2)], log, state_file=state) == 1
    assert not others[0].running()
    others = [sleeper("api")]
    started = time.monotonic()
    assert supervise([*others, exits("camera", 0)], log, state_file=state) == 0
    assert time.monotonic() - started >= 2.0  # the last frames drain before the stop
    assert not others[0].running()


def test_a_process_that_never_started_has_no_pid():
    assert sleeper("api").pid is None

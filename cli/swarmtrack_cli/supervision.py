"""When to restart a stage that exited, and the one loop that does it for ``swarmtrack up`` and
``swarmtrack host`` (:func:`supervise`).

``RestartPolicy``, exponential backoff with a crash-loop limit, is a pure policy (no processes,
no clock of its own), so it is tested with a fake clock:

* the first restart waits ``initial_s`` (0.5 s), each further one twice as long, up to ``max_s`` (30 s);
* a stage that ran healthy for ``reset_after_s`` (60 s) before it exited starts again at ``initial_s``;
* a stage that exits ``max_crashes`` (5) times within ``window_s`` (60 s) is given up on: it stays
  stopped, with a message saying so, and the other stages go on.

Warm standbys (``Supervisor``, children with ``standby``): a child that has run ``spare_after_s``
(5 s) gets a spare, a process that has already imported and prepared everything and waits to be
told to go (``ServiceProcess.start_spare``); one spare starts at a time, ``spare_stagger_s`` (2 s)
apart, so their imports do not all land on the running stages at once. The first exit (the
backoff's first step) is then replaced at once by the spare instead of a cold start after 0.5 s;
a crash loop still waits its backoff (the spare, if one is ready by then, takes over after it),
still stops after 5 exits in 60 s, and gets no new spare while its processes die within
``spare_after_s``. Restarts are counted the same either way.

``Supervisor.run`` sleeps until something is due: a process exits (each has a thread blocked in
its wait, ``ServiceProcess.on_exit``), a backoff ends, a spare's time comes, or ``stop``. It never
polls, so a stage's recovery starts the moment its process is gone.
"""

from __future__ import annotations

import collections
import json
import os
import queue
import time
from dataclasses import dataclass, field

from swarmtrack_shared.service import RESTARTS_ENV, stop_on_signals

from .processes import stop_all


@dataclass(frozen=True)
class Decision:
    """What to do about one exit: restart after ``delay_s``, or give up (``restart`` False)."""

    restart: bool
    delay_s: float
    restarts: int  # restarts so far, this one included when ``restart``
    reason: str


@dataclass
class RestartPolicy:
    initial_s: float = 0.5
    max_s: float = 30.0
    factor: float = 2.0
    reset_after_s: float = 60.0
    max_crashes: int = 5
    window_s: float = 60.0
    restarts: int = 0
    _next_delay: float = field(default=0.0, init=False)
    _exits: collections.deque = field(default_factory=collections.deque, init=False)

    def __post_init__(self) -> None:
        if not 0 < self.initial_s <= self.max_s or self.factor < 1 or self.max_crashes < 1:
            raise ValueError("need 0 < initial_s <= max_s, factor >= 1, max_crashes >= 1")
        self._next_delay = self.initial_s

    def on_exit(self, now: float, started_at: float) -> Decision:
        """The stage started at ``started_at`` exited at ``now`` (seconds on any monotonic clock)."""
        if now - started_at >= self.reset_after_s:
            self._next_delay = self.initial_s  # it had been healthy long enough: a fresh failure
        self._exits.append(now)
        while self._exits and now - self._exits[0] > self.window_s:
            self._exits.popleft()
        if len(self._exits) >= self.max_crashes:
            return Decision(False, 0.0, self.restarts,
                            f"exited {len(self._exits)} times within {self.window_s:.0f} s")
        delay = self._next_delay
        self._next_delay = min(self.max_s, delay * self.factor)
        self.restarts += 1
        return Decision(True, delay, self.restarts, "restarting")


class Supervisor:
    """Keeps a set of children running: restarts those that exit, per a ``RestartPolicy`` each.

    Children are ``ServiceProcess``-like (``name``, ``env``, ``on_exit``, ``start()``,
    ``running()``, ``returncode``, ``pid``; for standbys ``standby``, ``spare``, ``start_spare()``,
    ``spare_waiting()``, ``stop_spare()``, ``spare_failures``, ``from_spare``). :meth:`run` keeps
    them running; :meth:`poll` is one step of it, which returns why everything should stop
    (``"finished"``: a child listed in ``finish_ok`` exited with status 0, such as a camera at the
    end of its frames; ``"config"``: a child exited with status 2, a configuration error that no
    restart mends), or None to go on.
    """

    MAX_SPARE_FAILURES = 3  # spares of one child that died unused: stop making them (its log says why)

    def __init__(self, children, logger, *, clock=None, policy=RestartPolicy, finish_ok=("camera",),
                 state_file=None, spare_after_s: float = 5.0, spare_stagger_s: float = 2.0) -> None:
        self.children = list(children)
        self._log, self._clock = logger, clock or time.monotonic
        self._policy = {c.name: policy() for c in self.children}
        self._started: dict[str, float] = {}
        self._restart_at: dict[str, float] = {}
        self.given_up: set[str] = set()
        self._finish_ok, self._state_file = set(finish_ok), state_file
        self._spare_after_s, self._spare_stagger_s = spare_after_s, spare_stagger_s
        self._last_spare = float("-inf")
        # Exits and stop() land here; SimpleQueue.put is safe even inside a signal handler.
        self._wakeups: queue.SimpleQueue = queue.SimpleQueue()
        for child in self.children:
            child.on_exit = self._wake

    def _wake(self) -> None:
        self._wakeups.put("exit")

    def stop(self) -> None:
        """End :meth:`run` (from any thread, or a signal handler); the children are left as they are."""
        self._wakeups.put("stop")

    def run(self) -> str | None:
        """Supervise until :meth:`stop` (None) or until :meth:`poll` says why everything should stop."""
        while (outcome := self.poll()) is None:
            due = self._next_due()
            timeout = None if due is None else max(0.0, due - self._clock())
            try:
                if self._wakeups.get(timeout=timeout) == "stop":
                    return None
            except queue.Empty:
                pass  # a backoff has ended or a spare is due
        return outcome

    def restarts(self, name: str) -> int:
        return self._policy[name].restarts

    def start_all(self) -> None:
        for child in self.children:
            self._start(child)

    def _start(self, child) -> None:
        child.env[RESTARTS_ENV] = str(self.restarts(child.name))
        child.start()
        self._started[child.name] = self._clock()
        self._write_state()

    def _restart(self, child) -> None:
        self._start(child)
        self._log.warning("restarted %s (pid %d, restart %d)%s", child.name, child.pid, self.restarts(child.name),
                          " from its warm standby" if child.from_spare else "")

    def _spare_due(self, child) -> float | None:
        """When a running child gets its spare: once it has run ``spare_after_s`` and the last
        spare started ``spare_stagger_s`` ago (one at a time); None: no standby, one waits
        already, or its spares keep dying."""
        if not child.standby or child.spare_failures >= self.MAX_SPARE_FAILURES or child.spare_waiting():
            return None
        return max(self._started[child.name] + self._spare_after_s, self._last_spare + self._spare_stagger_s)

    def _next_due(self) -> float | None:
        """The soonest end of a backoff or spare start; None: nothing until a process exits."""
        spares = [self._spare_due(c) for c in self.children
                  if c.name not in self.given_up and c.name not in self._restart_at and c.running()]
        return min([*self._restart_at.values(), *(due for due in spares if due is not None)], default=None)

    def _keep_spare(self, child, now: float) -> None:
        due = self._spare_due(child)
        if due is None or now < due:
            return
        child.start_spare()
        self._last_spare = now
        self._write_state()

    def poll(self) -> str | None:
        now = self._clock()
        for child in self.children:
            name = child.name
            if name in self.given_up:
                continue
            if name in self._restart_at:
                if now >= self._restart_at[name]:
                    del self._restart_at[name]
                    self._restart(child)
                continue
            if child.running():
                self._keep_spare(child, now)
                continue
            status = child.returncode
            if status == 0 and name in self._finish_ok:
                return "finished"
            if status == 2:
                self._log.error("%s exited with a configuration error (status 2); stopping everything", name)
                return "config"
            policy = self._policy[name]
            decision = policy.on_exit(now, self._started[name])
            if decision.restart and decision.delay_s <= policy.initial_s and child.spare_waiting():
                self._log.warning("%s exited with status %s; its warm standby takes over now (restart %d)",
                                  name, status, decision.restarts)
                self._restart(child)
            elif decision.restart:
                self._log.warning("%s exited with status %s; restarting it in %.1f s (restart %d)",
                                  name, status, decision.delay_s, decision.restarts)
                self._restart_at[name] = now + decision.delay_s
            else:
                child.stop_spare()
                self.given_up.add(name)
                self._log.error("%s exited with status %s and %s: not restarting it again "
                                "(the other stages go on; fix it and run again)", name, status, decision.reason)
            self._write_state()
        return None

    def _write_state(self) -> None:
        """``{"launcher": pid, "children": {name: {"pid", "restarts", "state"}}, "standbys": {name:
        pid}}`` for operators and tests."""
        if self._state_file is None:
            return
        children = {}
        for c in self.children:
            state = ("given_up" if c.name in self.given_up else "restarting" if c.name in self._restart_at
                     else "running" if c.running() else "exited")
            children[c.name] = {"pid": c.pid, "restarts": self.restarts(c.name), "state": state}
        tmp = f"{self._state_file}.tmp"
        with open(tmp, "w") as f:
            json.dump({"launcher": os.getpid(), "children": children,
                       "standbys": {c.name: c.spare.pid for c in self.children if c.spare is not None}}, f, indent=1)
        os.replace(tmp, self._state_file)


def supervise(children, logger, *, state_file: str) -> int:
    """``swarmtrack up``'s and ``swarmtrack host``'s run (main thread: it takes SIGINT and SIGTERM).

    Starts ``children`` and keeps them running until a signal (status 0), the camera's last frame
    (0, after 2 s for it to drain through the pipeline) or a configuration error (1), then stops
    them all.
    """
    supervisor = Supervisor(children, logger, state_file=state_file)
    stop_on_signals(supervisor.stop)
    try:
        supervisor.start_all()
        outcome = supervisor.run()
        if outcome == "finished":
            logger.info("camera finished its frames; stopping")
            time.sleep(2.0)
    finally:
        stop_all(children)
    return 0 if outcome in (None, "finished") else 1

"""Every camera's rig description (intrinsics, pose in the world), for the viewers.

The camera is the source of truth for its geometry and serves it on ``keys.rig(rig)``; the API and
the ROS 2 bridge ask every rig they follow (one ``get`` on the wildcard key, or one per rig) every
``interval_s`` from a thread of their own (never from a zenoh callback), so a rig that starts,
moves (re-registered) or is replaced shows up within an interval. A reply that is not a
``StereoRig`` is logged, counted (``rig.malformed``) and dropped; a rig that stops answering keeps
its last pose (a rig's pose does not change because its camera restarts).
"""

from __future__ import annotations

import logging
import threading

import zenoh
from pydantic import ValidationError

from .bus import Counters
from .rig import StereoRig

log = logging.getLogger("swarmtrack.rig_poses")
QUERY_TIMEOUT_S = 1.0


class RigPoses:
    """The latest ``StereoRig`` each camera answered on ``rig_keys``, asked every ``interval_s``."""

    def __init__(self, rig_keys: list[str], interval_s: float, counters: Counters) -> None:
        self._keys, self._interval_s, self._counters = rig_keys, interval_s, counters
        self._rigs: dict[str, StereoRig] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rig-poses", daemon=True)
        self._session: zenoh.Session | None = None

    def start(self, session: zenoh.Session) -> None:
        if self._interval_s > 0:
            self._session = session
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=QUERY_TIMEOUT_S + 5)

    def rigs(self) -> dict[str, StereoRig]:
        """rig id -> its latest description."""
        with self._lock:
            return dict(self._rigs)

    def ask(self) -> None:
        """One round of queries (the thread's; a test may call it directly)."""
        for key in self._keys:
            for reply in self._session.get(key, timeout=QUERY_TIMEOUT_S):
                if reply.ok is None:
                    continue
                try:
                    rig = StereoRig.model_validate_json(reply.ok.payload.to_bytes())
                except ValidationError as error:
                    self._counters.inc("rig.malformed")
                    log.warning("dropped a malformed rig description from %s: %s", reply.ok.key_expr,
                                error.errors()[0]["msg"] if error.errors() else error)
                    continue
                self._counters.inc("rig.received")
                with self._lock:
                    self._rigs[rig.rig_id] = rig

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.ask()
            except Exception:  # a closed session at shutdown, a router going away: try again later
                if not self._stop.is_set():
                    log.exception("asking the cameras for their rigs failed")
            self._stop.wait(self._interval_s)

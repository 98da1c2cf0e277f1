"""Recovery, measured (issue 13): kill -9 each stage mid-run at 25 fps; ``swarmtrack up``'s
supervisor (the same ``Supervisor`` loop, woken by each exit, warm standbys on) replaces it, and
the test checks what must survive.

The real services run as processes over a real zenoh router (classical detector, 10 drones,
camera seqs from the wall clock). Before each kill every stage has a warm standby that has
finished preparing. Per stage the test prints the start-up (the standby's hand-over -> its
first "ready" log line) and the recovery (kill -> new tracks in the API's history), and
asserts: tracks flow again within RECOVERY_BOUND_S; the tracker's ids survive its restart; the
history has every TracksMsg of the API's outage; a killed detector's in-flight frames are
announced as dropped (and none of them is also tracked); a restarted camera's seqs lie above
the old ones. It also prints each standby's resident memory (what keeping it costs).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sqlite3
import threading
import time
from contextlib import closing
from pathlib import Path

import httpx
import pytest

from swarmtrack_cli.processes import ServiceProcess, service_env, stop_all
from swarmtrack_cli.supervision import Supervisor
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, subscribe_decoded, wait_for
from swarmtrack_shared.testing import client_session, free_port, local_router

pytestmark = pytest.mark.integration
READY = {"api": "subscribed to", "tracker": "track ids of rig", "triangulator": "rig rig0: fx",
         "detector": "ready for rig", "camera": "rig rig0:"}
STANDBY_READY = "warm standby ready"  # swarmtrack_shared.service.await_go's line
FLOW_BOUND_S = 60.0  # how long to wait for anything at all
# kill -> tracks again, per stage: the 2 s (measured 0.4-1.0 s on the 2-core machine at load 9-12)
RECOVERY_BOUND_S = 2.0


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


def save_measurements(name: str, figures: dict) -> None:
    """With SWARMTRACK_MEASURE_OUT set (benchmarks/measure_tests.py), a passing test's figures go to
    <dir>/<name>.json, which the recovery table of docs/deployment.md is written from."""
    if out := os.environ.get("SWARMTRACK_MEASURE_OUT"):
        (Path(out) / f"{name}.json").write_text(json.dumps(figures, indent=1))


def newest_t(db_path) -> float:
    with closing(sqlite3.connect(db_path)) as conn:
        return conn.execute("SELECT coalesce(max(t), 0) FROM track_states").fetchone()[0]


def query(db_path, sql, *args):
    with closing(sqlite3.connect(db_path)) as conn:
        return conn.execute(sql, args).fetchall()


def confirmed_track_count(db_path) -> int:
    """0 until the API has created the history: its file appears a moment before its tables."""
    try:
        return len(query(db_path, "SELECT DISTINCT track_id FROM track_states WHERE status = 'confirmed'"))
    except sqlite3.OperationalError:
        return 0


def test_each_stage_killed_and_restarted_recovers(tmp_path):
    db_path = tmp_path / "history.sqlite3"
    api_port = free_port()
    with local_router() as router, client_session(router) as session:
        seen_tracks: dict[int, tuple[float, int]] = {}  # seq -> (wall time received, tracks), off the bus
        lost_seqs: list[int] = []
        subs = [
            subscribe_decoded(session, keys.tracks("rig0"), lambda p, a: schemas.decode(schemas.TracksMsg, p, a),
                              lambda m: seen_tracks.setdefault(m.seq, (time.time(), len(m.tracks))), Counters(),
                              logging.getLogger("test"), "tracks"),
            subscribe_decoded(session, keys.dropped("rig0"), lambda p, a: schemas.decode(schemas.FrameDroppedMsg, p, a),
                              lambda m: lost_seqs.append(m.seq) if m.reason == "worker_lost" else None, Counters(),
                              logging.getLogger("test"), "dropped"),
        ]
        stats = {"stats_interval_s": 0}
        procs = {
            "api": ServiceProcess("api", "swarmtrack_api", service_env("API", router, port=api_port,
                                                                       db_path=str(db_path)), tmp_path / "api.log", standby=True),
            "tracker": ServiceProcess("tracker", "swarmtrack_tracker", service_env(
                "TRACKER", router, state_dir=str(tmp_path / "state"), snapshot_max_age_s=30, **stats),
                tmp_path / "tracker.log", standby=True),
            "triangulator": ServiceProcess("triangulator", "swarmtrack_triangulator",
                                           service_env("TRIANGULATOR", router, **stats), tmp_path / "triangulator.log", standby=True),
            "detector": ServiceProcess("detector", "swarmtrack_detector", service_env(
                "DETECTOR", router, instance_id="det-0", backend={"type": "classical"}, **stats),
                tmp_path / "detector.log", standby=True),
            "camera": ServiceProcess("camera", "swarmtrack_camera", service_env(
                "CAMERA", router, speed=1.0, seq_origin="clock", wait_for_detectors_s=60, **stats),
                tmp_path / "camera.log", standby=True),
        }
        supervisor = Supervisor(procs.values(), logging.getLogger("test.supervisor"))
        supervisor.start_all()
        loop = threading.Thread(target=supervisor.run, name="supervisor", daemon=True)
        loop.start()
        kills = dict.fromkeys(procs, 0)
        results, standby_rss = {}, {}
        try:
            assert wait_for(lambda: confirmed_track_count(db_path) >= 8,
                            120, 0.5), "\n".join(p.output()[-1500:] for p in procs.values())
            time.sleep(2.0)

            def spares_ready() -> bool:  # every stage's standby has printed that it waits
                return all(p.spare is not None and p.output().count(STANDBY_READY) == 1 + kills[n]
                           for n, p in procs.items())

            def kill_and_restart(name: str, freeze_s: float = 0.0) -> dict:
                proc = procs[name]
                assert wait_for(spares_ready, FLOW_BOUND_S, 0.1), {n: (p.spare, p.output().count(STANDBY_READY))
                                                                   for n, p in procs.items()}
                standby_rss.update((n, rss_mb(p.spare.pid)) for n, p in procs.items() if n not in standby_rss)
                spare_pid, old_pid = proc.spare.pid, proc.pid
                log_len = len(proc.output())
                if freeze_s:  # SIGSTOP first: frames sent meanwhile stay in flight, unanswered, at the kill
                    os.kill(proc.pid, signal.SIGSTOP)
                    time.sleep(freeze_s)
                killed = time.time()
                os.kill(old_pid, signal.SIGKILL)  # our own child, by PID; the supervisor replaces it
                kills[name] += 1
                assert wait_for(lambda: proc.pid != old_pid, 10, 0.01), f"{name} was not replaced"
                started = time.time()
                assert proc.pid == spare_pid and proc.from_spare, f"{name}: not replaced by its standby"
                marker = READY[name]
                ready = None
                if marker:
                    wait_for(lambda: marker in proc.output()[log_len:], FLOW_BOUND_S, 0.05)
                    ready = time.time()
                flowing = wait_for(lambda: newest_t(db_path) > killed and
                                   query(db_path, "SELECT count(*) FROM track_states WHERE t > ?", killed)[0][0] > 0,
                                   FLOW_BOUND_S, 0.05)
                assert flowing, f"no tracks after restarting {name}:\n{proc.output()[-3000:]}"
                back = time.time()
                result = {"killed": killed, "down_s": started - killed,  # no live process meanwhile
                          "startup_s": None if ready is None else ready - started,
                          "recovery_s": back - killed, "after_start_s": back - started, "freeze_s": freeze_s,
                          "standby": True, "standby_rss_mb": standby_rss[name]}
                results[name] = result
                assert result["recovery_s"] < RECOVERY_BOUND_S, f"{name}: tracks again only after {result['recovery_s']:.2f} s"
                return result

            # Tracker: ids survive.
            before_t = newest_t(db_path)
            ids_before = {i for (i,) in query(db_path, "SELECT track_id FROM track_states WHERE t > ? AND "
                                              "status = 'confirmed'", before_t - 0.5)}
            kill_and_restart("tracker")
            time.sleep(2.0)
            after_t = newest_t(db_path)
            ids_after = {i for (i,) in query(db_path, "SELECT track_id FROM track_states WHERE t > ? AND "
                                             "status = 'confirmed'", after_t - 0.5)}
            results["tracker"]["ids"] = (len(ids_before), len(ids_before & ids_after), len(ids_after))
            assert "restored" in procs["tracker"].output(), procs["tracker"].output()[-2000:]
            assert len(ids_before & ids_after) >= len(ids_before) // 2, (ids_before, ids_after)

            # API: no gap in the history across its outage (the hand-over and its start-up).
            kill_and_restart("api")
            killed = results["api"]["killed"]
            time.sleep(3.0)  # a window of 20+ messages even when load drops frames
            assert wait_for(lambda: httpx.get(f"http://127.0.0.1:{api_port}/health", timeout=2).status_code == 200,
                            30, 0.2)
            # Every TracksMsg with tracks published from 1 s before the kill to 1.5 s ago (a frame
            # with no track adds no rows).
            window = sorted(s for s, (at, n) in seen_tracks.items() if killed - 1.0 <= at <= time.time() - 1.5 and n)
            stored = {s for (s,) in query(db_path, "SELECT DISTINCT seq FROM track_states WHERE seq >= ?", window[0])}
            missing = [s for s in window if s not in stored]
            results["api"]["window"] = (len(window), len(window) - len(missing))
            assert len(window) > 20 and not missing, missing
            assert query(db_path, "SELECT count(*) FROM (SELECT 1 FROM track_states GROUP BY rig_id, track_id, seq "
                         "HAVING count(*) > 1)")[0][0] == 0

            # Detector: its in-flight frames are announced as dropped, never tracked as well.
            kill_and_restart("detector", freeze_s=0.3)
            assert wait_for(lambda: len(lost_seqs) >= 1, 10), "no frame announced as lost with the detector"
            results["detector"]["lost_with_worker"] = len(lost_seqs)
            assert not set(lost_seqs) & set(seen_tracks)

            kill_and_restart("triangulator")

            # Camera: new seqs above the old ones.
            old_max = query(db_path, "SELECT max(seq) FROM track_states")[0][0]
            kill_and_restart("camera")
            killed = results["camera"]["killed"]
            new_min = query(db_path, "SELECT min(seq) FROM track_states WHERE t > ?", killed)[0][0]
            assert new_min > old_max
            save_measurements("recovery", results)
        finally:
            supervisor.stop()
            loop.join(5)
            for name, r in results.items():
                print(f"\nrecovery {name}: down {r['down_s']:.2f} s, standby {r['standby_rss_mb']:.0f} MB RSS, start-up "
                      f"{'-' if r['startup_s'] is None else format(r['startup_s'], '.2f')} s, tracks again "
                      f"{r['recovery_s']:.2f} s after the kill ({r['after_start_s']:.2f} s after the start)"
                      + "".join(f", {k} {v}" for k, v in r.items() if k in ("ids", "window", "lost_with_worker")))
            stop_all(list(procs.values()))
            for sub in subs:
                sub.undeclare()

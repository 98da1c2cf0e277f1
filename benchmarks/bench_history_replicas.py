"""Two API replicas on one PostgreSQL history under the demo, across a replica kill and a
database outage: every state on the bus is stored exactly once.

Runs ``swarmtrack up`` (the simulated rig, its API as replica A, history on a PostgreSQL server
this script starts) and a second API process (replica B) on the same server; this process
listens to the tracks on the bus itself. At ``--kill-at`` s replica B gets SIGKILL and is
started again 5 s later (as Kubernetes restarts a pod: it backfills what it missed from the
tracker's cache); at ``--outage-at`` s the database server stops for ``--outage-s`` s (fast
shutdown: connections cut) and starts again. The camera stops after ``--frames`` frames and
``swarmtrack up`` ends, its API (replica A) with it. Then:

- missing / extra: states (rig, track, seq) on the bus and not in the history, and the reverse;
- duplicates: rows beyond one per (rig, track, seq);
- replica A served current tracks during the outage (GET /api/v1/tracks every 0.5 s);
- a replica started afterwards (C) answers every page of the same queries as B, row for row.

    .venv/bin/python benchmarks/bench_history_replicas.py --scenario paper_30 --frames 2250
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import psycopg
from swarmtrack_shared import bus, keys, schemas
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.testing import client_settings, free_port
from swarmtrack_shared.testing_postgres import PostgresServer

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def clean_env(**values: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SWARMTRACK_")}
    env.update(values)
    return env


def start_replica(router: str, url: str, port: int) -> subprocess.Popen:
    env = clean_env(SWARMTRACK_API_PORT=str(port), SWARMTRACK_API_DB_URL=url,
                    SWARMTRACK_API_BUS__CONNECT=f'["{router}"]', SWARMTRACK_API_BUS__CONNECT_TIMEOUT_MS="-1")
    return subprocess.Popen([sys.executable, "-m", "swarmtrack_api"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT)


def get(url: str, **params) -> httpx.Response | None:
    try:
        return httpx.get(url, params=params, timeout=5.0)
    except httpx.HTTPError:
        return None


def ready(base: str) -> bool:
    response = get(f"{base}/ready")
    return response is not None and response.status_code == 200


def every_page(base: str, **query) -> list[dict]:
    rows, cursor = [], None
    while True:
        page = httpx.get(f"{base}/api/v1/history", params={**query, "limit": 10_000, "class": "all",
                                                             **({"cursor": cursor} if cursor else {})},
                         timeout=60.0).json()
        rows.extend(page["data"])
        cursor = page["next"]
        if not cursor:
            return rows


class BusListener:
    """Every (rig, track, seq) of every TracksMsg on the bus, as the API replicas receive them."""

    def __init__(self, router: str) -> None:
        self.states: set[tuple[str, int, int]] = set()
        self.messages = 0
        self._lock = threading.Lock()
        settings = client_settings(router).model_copy(update={"connect_timeout_ms": -1})
        self._session = bus.open_session(settings)
        self._subscriber = self._session.declare_subscriber(keys.any_rig(keys.tracks), self._on_sample)

    def _on_sample(self, sample) -> None:
        message = schemas.decode(schemas.TracksMsg, sample.payload.to_bytes(),
                                 sample.attachment.to_bytes() if sample.attachment is not None else None)
        with self._lock:
            self.messages += 1
            self.states.update((message.rig_id, track.id, message.seq) for track in message.tracks)

    def count(self) -> int:
        with self._lock:
            return len(self.states)

    def close(self) -> None:
        self._subscriber.undeclare()
        self._session.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="paper_30")
    parser.add_argument("--frames", type=int, default=2250, help="frames the camera sends (25 fps: 90 s)")
    parser.add_argument("--kill-at", type=float, default=15.0, help="s after the first tracks: SIGKILL replica B")
    parser.add_argument("--outage-at", type=float, default=30.0, help="s after the first tracks: database down")
    parser.add_argument("--outage-s", type=float, default=30.0)
    args = parser.parse_args()
    router = f"tcp/127.0.0.1:{free_port()}"
    port_a, port_b, port_c = free_port(), free_port(), free_port()
    base_a, base_b, base_c = (f"http://127.0.0.1:{p}" for p in (port_a, port_b, port_c))
    served_during_outage: list[bool] = []
    with PostgresServer(durable=True) as server, tempfile.TemporaryDirectory() as tmp:
        url = server.create_database("demo")
        up = subprocess.Popen([str(BIN / "swarmtrack"), "up", "--router", router, "--api-port", str(port_a),
                               "--history", url, "--scenario", args.scenario, "--max-frames", str(args.frames),
                               "--state-dir", str(Path(tmp) / "state")],
                              env=clean_env(), cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        replica_b = None
        try:
            listener = BusListener(router)
            replica_b = start_replica(router, url, port_b)
            assert wait_for(lambda: ready(base_a) and ready(base_b), 180.0, 0.5), "the replicas did not come up"
            assert wait_for(lambda: listener.count() > 0, 180.0, 0.2), "no tracks on the bus"
            start = time.monotonic()
            time.sleep(max(0.0, start + args.kill_at - time.monotonic()))
            replica_b.send_signal(signal.SIGKILL)
            replica_b.wait()
            time.sleep(5.0)
            replica_b = start_replica(router, url, port_b)
            time.sleep(max(0.0, start + args.outage_at - time.monotonic()))
            server.stop()
            outage_end = time.monotonic() + args.outage_s
            while time.monotonic() < outage_end:
                response = get(f"{base_a}/api/v1/tracks")
                served_during_outage.append(response is not None and response.status_code == 200
                                            and response.json()["count"] > 0)
                time.sleep(0.5)
            server.start()
            up.wait(timeout=args.frames / 25 + 600)  # the camera's last frame ends the demo, A with it
            time.sleep(2.0)  # the tracker's last messages, if any, reach the listener and B
            assert wait_for(lambda: (r := get(f"{base_b}/health")) is not None and r.json()["writer_backlog"] == 0
                            and r.json()["writer_queued"] == 0, 120.0, 0.5), "replica B did not store its backlog"
            time.sleep(1.0)
            health = get(f"{base_b}/health").json()
            own_router = bus.open_router([router])  # the demo's ended with it
            replica_c = start_replica(router, url, port_c)
            try:
                assert wait_for(lambda: ready(base_c), 60.0, 0.5)
                answers_b, answers_c = every_page(base_b), every_page(base_c)
                middle = answers_b[len(answers_b) // 2]["t"] if answers_b else 0.0
                window_b = every_page(base_b, start=middle, end=middle + 10)
                window_c = every_page(base_c, start=middle, end=middle + 10)
            finally:
                replica_c.send_signal(signal.SIGTERM)
                replica_c.wait(30)
                own_router.close()
            with psycopg.connect(url) as conn:
                stored = conn.execute("SELECT rig_id, track_id, seq FROM track_states").fetchall()
            on_bus, messages = set(listener.states), listener.messages
            listener.close()
        finally:
            for proc in (replica_b, up):
                if proc is not None and proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
                    try:
                        proc.wait(60)
                    except subprocess.TimeoutExpired:
                        proc.kill()
    in_db = set(map(tuple, stored))
    counters = health["counters"]
    print(f"Two API replicas on one PostgreSQL history under `swarmtrack up --scenario {args.scenario}` "
          f"({args.frames} frames); {platform.node()} ({platform.machine()}); replica B killed (SIGKILL) at "
          f"{args.kill_at:g} s and started again 5 s later, the database down {args.outage_s:g} s from {args.outage_at:g} s")
    print(f"{'TracksMsg on the bus':<44}{messages:>10,}")
    print(f"{'states on the bus (rig, track, seq)':<44}{len(on_bus):>10,}")
    print(f"{'rows in the history':<44}{len(stored):>10,}")
    print(f"{'missing (on the bus, not stored)':<44}{len(on_bus - in_db):>10,}")
    print(f"{'extra (stored, not seen on the bus)':<44}{len(in_db - on_bus):>10,}")
    print(f"{'duplicates':<44}{len(stored) - len(in_db):>10,}")
    print(f"{'replica B: writer retries / overflow / failed':<44}{counters.get('writer.retries', 0):>10,} / "
          f"{counters.get('writer.overflow_rows', 0):,} / {counters.get('writer.failed_rows', 0):,}")
    print(f"{'current tracks served during the outage':<44}{sum(served_during_outage):>10,} of "
          f"{len(served_during_outage)} requests")
    print(f"{'replica C answers as B (all / a 10 s window)':<44}{str(answers_b == answers_c):>10} / "
          f"{window_b == window_c} ({len(answers_b):,} / {len(window_b):,} rows)")


if __name__ == "__main__":
    main()

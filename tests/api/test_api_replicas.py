"""Several API replicas, one PostgreSQL history (issue 30), as real processes on a real server:
a replica killed with SIGKILL and the database stopped mid-run lose no state and add none twice;
every replica answers the same query with the same rows; current tracks stay served while the
database is down. (The 30 s outage under the whole demo: benchmarks/bench_history_replicas.py.)"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import httpx
import psycopg
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import declare_cached_publisher, wait_for
from swarmtrack_shared.testing import client_session, free_port
from swarmtrack_shared.testing_postgres import PostgresServer

TRACKS_PER_FRAME = 4


def start_replica(router_endpoint: str, url: str) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("SWARMTRACK_")}
    env.update(SWARMTRACK_API_PORT=str(port), SWARMTRACK_API_DB_URL=url,
               SWARMTRACK_API_BUS__CONNECT=f'["{router_endpoint}"]', SWARMTRACK_API_WRITER__FLUSH_INTERVAL_S="0.1",
               SWARMTRACK_API_WRITER__RETRY_MAX_S="0.5", SWARMTRACK_API_POSTGRES__CONNECT_TIMEOUT_S="1",
               SWARMTRACK_API_ANALYTICS__INTERVAL_S="0")
    proc = subprocess.Popen([sys.executable, "-m", "swarmtrack_api"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{port}"
    assert wait_for(lambda: _status(f"{base}/ready") == 200 or proc.poll() is not None, 30.0, 0.1)
    assert proc.poll() is None, proc.communicate()[0]
    return proc, base


def _status(url: str) -> int | None:
    try:
        return httpx.get(url, timeout=2.0).status_code
    except httpx.HTTPError:
        return None


def _all_history(base: str) -> list[dict]:
    rows, cursor = [], None
    while True:
        params = {"limit": 700, "class": ["drone", "bird", "airplane", "helicopter"]}
        if cursor:
            params["cursor"] = cursor
        page = httpx.get(f"{base}/api/v1/history", params=params, timeout=10.0).json()
        rows.extend(page["data"])
        cursor = page.get("next")
        if not cursor:
            return rows


def _stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=20)[0]
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()[0]


def test_replicas_lose_nothing_across_a_kill_and_a_database_outage(router_endpoint, make_track, make_tracks_msg):
    published: list[int] = []
    stop_publishing = threading.Event()
    with PostgresServer() as server, client_session(router_endpoint) as session:
        url = server.create_database("replicas")
        # The tracker's cache: what a replica missed while starting is fetched from it.
        pub = declare_cached_publisher(session, keys.tracks("rig0"), cache_samples=750)

        def publish() -> None:
            seq = 0
            while not stop_publishing.is_set():
                message = make_tracks_msg("rig0", seq, 1000.0 + 0.04 * seq,
                                          [make_track(i + 1, position=(0.01 * seq, float(i), 1.0))
                                           for i in range(TRACKS_PER_FRAME)])
                payload, attachment = schemas.encode(message)
                pub.put(payload, attachment=attachment)
                published.append(seq)
                seq += 1
                time.sleep(0.04)

        a, base_a = start_replica(router_endpoint, url)
        b, base_b = start_replica(router_endpoint, url)
        outputs = []
        publisher = threading.Thread(target=publish, daemon=True)
        publisher.start()
        try:
            time.sleep(2.0)
            b.send_signal(signal.SIGKILL)  # a replica dies mid-run: the other goes on alone
            b.communicate()
            time.sleep(1.0)
            server.stop()  # the database goes away
            time.sleep(0.5)
            during = httpx.get(f"{base_a}/api/v1/tracks", timeout=5.0)
            history_during = httpx.get(f"{base_a}/api/v1/history", timeout=10.0)
            health_during = httpx.get(f"{base_a}/health", timeout=10.0).json()
            time.sleep(2.0)
            server.start()
            time.sleep(1.5)
            stop_publishing.set()
            publisher.join(5)
            expected = len(published) * TRACKS_PER_FRAME
            assert wait_for(lambda: httpx.get(f"{base_a}/health", timeout=5).json()["writer_backlog"] == 0
                            and _count(url) >= expected, 30.0), (_count(url), expected)
            c, base_c = start_replica(router_endpoint, url)  # a replica started afterwards
            try:
                rows_a, rows_c = _all_history(base_a), _all_history(base_c)
            finally:
                outputs.append(_stop(c))
        finally:
            stop_publishing.set()
            outputs.append(_stop(a))
            pub.undeclare()
        assert during.status_code == 200 and during.json()["count"] == TRACKS_PER_FRAME, during.text
        assert history_during.status_code == 503 and "does not answer" in history_during.text
        assert health_during["history_answers"] is False and health_during["status"] == "degraded"
        with psycopg.connect(url) as conn:
            stored = conn.execute("SELECT seq, track_id FROM track_states ORDER BY seq, track_id").fetchall()
    assert stored == [(seq, track) for seq in sorted(published) for track in range(1, TRACKS_PER_FRAME + 1)]
    assert rows_a == rows_c and len(rows_a) == len(stored)
    assert all("Traceback" not in output for output in outputs), outputs


def _count(url: str) -> int:
    try:
        with psycopg.connect(url, connect_timeout=2) as conn:
            return conn.execute("SELECT count(*) FROM track_states").fetchone()[0]
    except psycopg.OperationalError:
        return -1

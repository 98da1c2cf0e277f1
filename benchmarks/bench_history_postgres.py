"""The PostgreSQL history at a day's volume: reads and retention at 65+ million rows.

A synthetic history of ``--tracks`` drones at ``--rate`` Hz for ``--hours`` hours (30 at 25 Hz:
2.7 million states an hour, 65 million a day; every tenth track a bird; each track id lives one
hour) is bulk-loaded into the API's own schema (``PostgresHistory``: partitions of an hour, its
indexes), each hour loaded into a bare table, indexed, then attached as a partition, as one loads
a partitioned table in bulk. (Ingest through the API's writer: bench_api_ingest.py.) Then, through
``PostgresHistory``'s own methods, the reads the API serves, each ``--repeats`` times at random
places, and retention of all but the last hour (dropping a day of partitions):

    .venv/bin/python benchmarks/bench_history_postgres.py --hours 25        # about 15 min here

The server is one this script starts (Debian's binaries, on a temp dir and a loopback port, its
default settings; fsync and synchronous commit on) unless ``--url`` names one (its database is
then filled: give an empty one).
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import random
import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import psycopg
from swarmtrack_shared.testing_postgres import PostgresServer

from swarmtrack_api.store import HistoryQuery
from swarmtrack_api.store_postgres import PostgresHistory, page_sql

HOUR_S = 3600.0


def load_hour(url: str, hour: int, tracks: int, rate_hz: float, indexes: list[str]) -> int:
    """One hour of states into a bare table, indexed like the parent, attached as its partition."""
    name = f"track_states_p{hour}"
    frames = int(HOUR_S * rate_hz)
    with psycopg.connect(url, autocommit=True) as conn:
        conn.execute("SET synchronous_commit = off")  # a bulk load; the reads measured do not depend on it
        conn.execute(f"CREATE TABLE {name} (LIKE track_states INCLUDING DEFAULTS)")
        # frame f of the hour, track k: the id of track k lives this hour only; t = f / rate
        conn.execute(f"""
            INSERT INTO {name} (row_id, rig_id, track_id, seq, t, status, predicted, x, y, z, vx, vy, vz,
                                cxx, cxy, cxz, cyy, cyz, czz, age, hits, last_seen_s, class_id, class_score)
            SELECT g.f::bigint * {tracks} + k + 1, 'rig0', {hour * tracks} + k + 1, g.f, g.f / {rate_hz}, 'confirmed', 0,
                   sin(g.f * 0.01 + k), cos(g.f * 0.01 + k), 1.0 + 0.01 * k, 0.3, -0.1, 0.0,
                   1e-4, 0, 0, 1e-4, 0, 4e-4, g.f - {hour * frames}, g.f - {hour * frames}, g.f / {rate_hz},
                   CASE WHEN k % 10 = 9 THEN 1 ELSE 0 END, 0.9
            FROM generate_series({hour * frames}, {(hour + 1) * frames - 1}) AS g(f), generate_series(0, {tracks - 1}) AS k
        """)
        for definition in indexes:  # the parent's, on this table: ATTACH then adopts them
            conn.execute(definition.replace("ON ONLY public.track_states", f"ON {name}").replace(
                "INDEX track_states_", f"INDEX {name}_"))
        lo, hi = hour * HOUR_S, (hour + 1) * HOUR_S
        conn.execute(f"ALTER TABLE {name} ADD CONSTRAINT {name}_range CHECK (t >= {lo} AND t < {hi})")
        conn.execute(f"ALTER TABLE track_states ATTACH PARTITION {name} FOR VALUES FROM ({lo}) TO ({hi})")
        conn.execute(f"ALTER TABLE {name} DROP CONSTRAINT {name}_range")
        rows = frames * tracks
        conn.execute("INSERT INTO track_partitions (name, lo, hi, rows) VALUES (%s, %s, %s, %s)", (name, lo, hi, rows))
        return rows


def timed(fn, repeats: int) -> tuple[list[float], int]:
    """Milliseconds of each call, and the rows the last call returned."""
    times, rows = [], 0
    for _ in range(repeats):
        start = time.perf_counter()
        rows = fn()
        times.append(1000 * (time.perf_counter() - start))
    return times, rows


def p95(values: list[float]) -> float:
    return statistics.quantiles(values, n=20)[-1] if len(values) >= 2 else values[0]


def measure_reads(history: PostgresHistory, url: str, args, rng: random.Random) -> list:
    """Each read the API serves, ``args.repeats`` times at random places, at up to three layers."""
    end_t = args.hours * HOUR_S

    def window():
        t0 = rng.uniform(0, end_t - 10)
        return {"start": t0, "end": t0 + 10}

    def one_track():
        hour = rng.randrange(args.hours)
        return {"rig_id": "rig0", "track_id": hour * args.tracks + rng.randrange(args.tracks) + 1,
                "start": hour * HOUR_S, "end": (hour + 1) * HOUR_S}

    def http_params(query: dict, classes: str) -> tuple[str, dict]:
        params = {"start": query["start"], "end": query["end"], "limit": 10_000}
        if "track_id" in query:  # a track's history is every state of it, whatever its class
            return f"/api/v1/tracks/{query['track_id']}/history", {**params, "rig": query["rig_id"]}
        return "/api/v1/history", {**params, "class": classes}

    reads = [("10 s window, every class (one page)", window, None, "all"),
             ("10 s window, drones (the API's default)", window, (0,), "drone"),
             ("one track's hour, first page of 10,000", one_track, None, "all")]
    results = []
    with psycopg.connect(url, autocommit=True) as conn, contextlib.ExitStack() as stack:
        client = stack.enter_context(api_client(url))
        for name, place, classes, class_param in reads:
            def database(query, classes=classes):
                statement, params = page_sql(HistoryQuery(**query, class_ids=classes), 10_000)
                return len(conn.cursor(binary=True).execute(statement, params).fetchall())

            def through_history(query, classes=classes):
                return len(history.page(HistoryQuery(**query, class_ids=classes), 10_000)[0])

            def over_http(query, class_param=class_param):
                path, params = http_params(query, class_param)
                response = client.get(path, params=params)
                assert response.status_code == 200, response.text[:300]
                return response.json()["count"]

            # Each layer reads places of its own: none finds its pages cached by another's read.
            layers, counts = [], set()
            for layer in (database, through_history, over_http):
                layer(place())  # connections made, plans cached
                times = []
                for _ in range(args.repeats):
                    query = place()
                    start = time.perf_counter()
                    counts.add(layer(query))
                    times.append(1000 * (time.perf_counter() - start))
                layers.append(times)
            results.append((name, max(counts), layers))
        times = []
        for _ in range(max(3, args.repeats // 4)):  # 90,000 states each: fewer repeats
            history_query = HistoryQuery(**one_track())
            start = time.perf_counter()
            whole = sum(1 for _ in history.iter_rows(history_query, chunk_rows=10_000))
            times.append(1000 * (time.perf_counter() - start))
        results.append(("one track's hour, all of it (export cursor)", whole, [[], times, []]))
    return results


@contextlib.contextmanager
def api_client(url: str):
    """The API app on this history (a router of its own for its bus), through the ASGI client."""
    from fastapi.testclient import TestClient
    from swarmtrack_shared.settings import build_settings
    from swarmtrack_shared.testing import client_settings, local_router

    from swarmtrack_api.app import create_app
    from swarmtrack_api.settings import ApiSettings

    with local_router() as endpoint:
        settings = build_settings(ApiSettings, environ={}, bus=client_settings(endpoint), db_url=url,
                                  analytics={"interval_s": 0})
        with TestClient(create_app(settings)) as client:
            yield client


def measure_retention(history: PostgresHistory, url: str, args) -> list[tuple[str, int, int, float, float]]:
    """Three passes of the writer's retention: (1) all but the last hour, its cutoff on a partition
    boundary (whole partitions only: a day of them); (2) the steady state: 10 s of new frames
    through the writer, then retention again (10 s of states deleted row by row); (3) the worst
    case, a cutoff in mid-partition (half an hour of states deleted row by row)."""
    rate, tracks = args.rate, args.tracks
    frames = int(args.hours * HOUR_S * rate)
    newest = (frames - 1) / rate
    keep_s = newest - (args.hours - 1) * HOUR_S  # newest - keep_s is the last hour's start
    passes = []

    def run(name: str, max_age_s: float) -> None:
        with contextlib.closing(history.open_writer()) as writer:
            start = time.perf_counter()
            deleted = writer.apply_retention(max_age_s=max_age_s, max_rows=None, drop_files=False)
            trim_ms = 1000 * (time.perf_counter() - start)
            start = time.perf_counter()
            dropped = writer.drop_detached()
            drop_ms = 1000 * (time.perf_counter() - start)
        passes.append((name, deleted, dropped, trim_ms, drop_ms))

    run(f"all but the last hour ({args.hours - 1} h)", keep_s)
    with contextlib.closing(history.open_writer()) as writer:  # 10 s more, as the API writes them
        for f in range(frames, frames + int(10 * rate)):
            writer.insert([("rig0", (args.hours + 1) * tracks + k + 1, f, f / rate, "confirmed", 0, 0.0, 0.0, 1.0,
                            0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 1e-4, 0.0, 4e-4, 1, 1, f / rate, 0, 1.0)
                           for k in range(tracks)])
    run("steady state: 10 s later", keep_s)
    run("cutoff in mid-partition: half an hour more", keep_s - HOUR_S / 2)
    return passes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hours", type=int, default=25)
    parser.add_argument("--tracks", type=int, default=30)
    parser.add_argument("--rate", type=float, default=25.0)
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--loaders", type=int, default=2, help="hours loaded at once")
    parser.add_argument("--url", default=None, help="an empty database on a server of yours (default: start one)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    with contextlib.ExitStack() as stack:
        if args.url is None:
            server = stack.enter_context(PostgresServer(durable=True))
            url = server.create_database("bench")
        else:
            url = args.url
        history = PostgresHistory(url, partition_s=HOUR_S)
        stack.callback(history.close)
        with psycopg.connect(url) as conn:
            indexes = [d for (d,) in conn.execute("SELECT indexdef FROM pg_indexes WHERE tablename = 'track_states'")]
            version = conn.execute("SHOW server_version").fetchone()[0]
        start = time.perf_counter()
        with ThreadPoolExecutor(args.loaders) as pool:
            rows = sum(pool.map(lambda h: load_hour(url, h, args.tracks, args.rate, indexes), range(args.hours)))
        with psycopg.connect(url, autocommit=True) as conn:
            frames = int(args.hours * HOUR_S * args.rate)
            conn.execute("SELECT setval(pg_get_serial_sequence('track_states', 'row_id'), %s)", (frames * args.tracks,))
            conn.execute("INSERT INTO rigs VALUES ('rig0', %s)", ((frames - 1) / args.rate,))
            conn.execute("ANALYZE track_states")
            with contextlib.suppress(psycopg.errors.InsufficientPrivilege):
                conn.execute("CHECKPOINT")  # the load's dirty pages written now, not during the reads
            size_gb = float(conn.execute("SELECT sum(pg_total_relation_size(name::regclass)) FROM track_partitions"
                                   ).fetchone()[0]) / 1e9
        load_s = time.perf_counter() - start
        assert history.count() == rows

        results = measure_reads(history, url, args, rng)
        retention = measure_retention(history, url, args)
        remaining = history.count()

    print(f"PostgreSQL {version} history at {rows:,} rows ({args.hours} h of {args.tracks} tracks at "
          f"{args.rate:g} Hz, {size_gb:.1f} GB with indexes); {platform.node()} ({platform.machine()}), "
          f"{args.repeats} reads each at random places, through PostgresHistory")
    print(f"bulk load: {load_s:.0f} s ({args.loaders} loaders)")
    print("reads, median / p95 ms: 'database' = the query and its rows as tuples (psycopg, binary); "
          "'history' = PostgresHistory (rows as dicts, what the API gets); 'HTTP' = GET through the app "
          "(ASGI client in process: validation, models, JSON)")
    print(f"{'read':<44}{'rows':>8}{'database':>16}{'history':>16}{'HTTP':>16}")
    for name, returned, layers in results:
        cells = "".join(f"{f'{statistics.median(t):.0f} / {p95(t):.0f}' if t else '-':>16}" for t in layers)
        print(f"{name:<44}{returned:>8,}{cells}")
    print("retention: 'trim ms' = the writer's transaction (partitions detached, rows across the cutoff deleted; "
          "every read after it is without them); 'files ms' = dropping the detached tables after it")
    print(f"{'retention pass':<46}{'rows':>12}{'partitions':>12}{'trim ms':>9}{'files ms':>10}")
    for name, deleted, dropped, trim_ms, drop_ms in retention:
        print(f"{name:<46}{deleted:>12,}{dropped:>12}{trim_ms:>9.0f}{drop_ms:>10.0f}")
    print(f"{remaining:,} rows left")


if __name__ == "__main__":
    main()

"""Ingest of the API gateway: TracksMsg of N tracks at R Hz -> current state + history, on each
history backend in turn (``--backend``): the SQLite file, and a PostgreSQL server this script
starts itself (Debian's binaries, durable settings: fsync and synchronous commit on, defaults
otherwise; on a temp dir and a loopback port).

Every tenth track is a bird, the rest drones (the history indexes each state's class). Three
measurements, printed as one table:
- writer alone: HistoryWriter fed as fast as it takes messages (upper bound of rows/s);
- reads of that history: a page of 1,000 drones (the default class) and of 1,000 birds;
- end to end: a publisher process (with the zenoh router) publishes pre-encoded TracksMsg at the
  target rate; this process runs the API runtime (subscribe, decode, current state, batched
  history writes) and reports sustained committed rows/s, drops, writer lag and its own CPU.

    .venv/bin/python benchmarks/bench_api_ingest.py --tracks 1000 --rate 25 --seconds 10
    .venv/bin/python benchmarks/bench_api_ingest.py --tracks 300 --rate 25 --seconds 30 --backend sqlite postgresql
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import multiprocessing as mp
import platform
import tempfile
import time
from pathlib import Path

from swarmtrack_shared import bus, keys, schemas
from swarmtrack_shared.bus import Counters, wait_for
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_settings, free_port
from swarmtrack_shared.testing_postgres import PostgresServer

from swarmtrack_api.runtime import ApiRuntime
from swarmtrack_api.settings import ApiSettings, RetentionSettings, WriterSettings
from swarmtrack_api.store import HistoryQuery, HistoryWriter, open_history


BIRD = schemas.class_id_of("bird")


def make_message(rig_id: str, seq: int, n_tracks: int, t: float) -> schemas.TracksMsg:
    tracks = [schemas.Track(id=i + 1, status="confirmed", predicted=False, position=(0.001 * i, 0.5, 1.0),
                            velocity=(0.3, -0.1, 0.0), covariance=((1e-4, 0, 0), (0, 1e-4, 0), (0, 0, 4e-4)),
                            age=seq, hits=seq, last_seen_s=t, class_id=BIRD if i % 10 == 9 else schemas.DRONE_CLASS,
                            class_score=0.9) for i in range(n_tracks)]
    return schemas.TracksMsg(rig_id=rig_id, seq=seq, capture_time_s=t, producer="bench", tracks=tracks)


def history_fields(backend: str, name: str, db_dir: Path, server: PostgresServer | None) -> dict:
    """The ApiSettings fields of a new, empty history called ``name`` on ``backend``."""
    if backend == "postgresql":
        return {"db_url": server.create_database(name)}
    return {"db_path": db_dir / f"{name}.sqlite3"}


def bench_writer(n_tracks: int, messages: int, fields: dict) -> dict:
    db = open_history(build_settings(ApiSettings, environ={}, **fields))
    counters = Counters()
    writer = HistoryWriter(db, WriterSettings(max_queued_rows=(messages + 1) * n_tracks), RetentionSettings(),
                           counters)
    batch = [make_message("rig0", seq, n_tracks, seq / 25) for seq in range(messages)]
    start = time.perf_counter()
    writer.start()
    for message in batch:
        writer.submit(message)
    writer.stop()
    elapsed = time.perf_counter() - start
    reads = {}
    for name, class_id in (("drones", schemas.DRONE_CLASS), ("birds", BIRD)):
        query = HistoryQuery(start=batch[len(batch) // 2].capture_time_s, class_ids=(class_id,))
        read_start = time.perf_counter()
        rows, _ = db.page(query, limit=1000)
        reads[name] = (len(rows), 1000 * (time.perf_counter() - read_start))
    db.close()
    return {"rows": writer.rows, "seconds": elapsed, "rows_per_s": writer.rows / elapsed, "reads": reads}


def _publisher(endpoint: str, n_tracks: int, rate_hz: float, seconds: float, ready, go, done) -> None:
    router = bus.open_router([endpoint])
    session = bus.open_session(client_settings(endpoint))
    publisher = bus.declare_publisher(session, keys.tracks("rig0"))
    frames = int(rate_hz * seconds)
    encoded = [schemas.encode(make_message("rig0", seq, n_tracks, 1000.0 + seq / rate_hz)) for seq in range(frames)]
    ready.set()
    go.wait()
    wait_for(lambda: publisher.matching_status.matching, 10.0)
    start = time.perf_counter()
    for seq, (payload, attachment) in enumerate(encoded):
        # Absolute schedule: a late frame does not push the later ones back.
        delay = start + seq / rate_hz - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        publisher.put(payload, attachment=attachment)
    done.wait(60)
    session.close()
    router.close()


def bench_end_to_end(n_tracks: int, rate_hz: float, seconds: float, fields: dict) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ctx = mp.get_context("spawn")
    ready, go, done = ctx.Event(), ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_publisher, args=(endpoint, n_tracks, rate_hz, seconds, ready, go, done))
    proc.start()
    ready.wait(120)
    settings = build_settings(ApiSettings, environ={}, bus=client_settings(endpoint), **fields)
    runtime = ApiRuntime(settings)
    runtime.start(asyncio.new_event_loop())  # no stream clients: the loop is never run
    expected = int(rate_hz * seconds) * n_tracks
    samples = []  # (wall s, committed rows, writer queue), sampled finely to time the commits
    cpu0, wall0 = time.process_time(), time.perf_counter()
    go.set()
    deadline = wall0 + seconds + 30
    while runtime.writer.rows < expected and time.perf_counter() < deadline:
        time.sleep(0.02)
        samples.append((time.perf_counter() - wall0, runtime.writer.rows, runtime.writer.queued))
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    counters = runtime.counters.snapshot()
    runtime.close()
    done.set()
    proc.join(30)
    # Sustained rate: rows committed after the first commit, over the time to the last commit
    # (both commits are one flush interval behind their frames, so the window is the publishing one).
    committed = [(t, rows) for t, rows, _ in samples if rows > 0]
    t_first, rows_first = committed[0]
    t_last, rows_last = next((t, rows) for t, rows in committed if rows == committed[-1][1])
    return {"rows": runtime.writer.rows, "expected": expected, "seconds": wall,
            "rows_per_s": (rows_last - rows_first) / max(t_last - t_first, 1e-9),
            "cpu_pct": 100 * cpu / wall, "max_queue": max(q for _, _, q in samples),
            "received": counters.get("tracks.received", 0), "malformed": counters.get("tracks.malformed", 0),
            "dropped": counters.get("writer.dropped", 0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tracks", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=25.0)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--backend", nargs="+", choices=("sqlite", "postgresql"), default=["sqlite"],
                        help="history backends, measured one after the other in this run")
    args = parser.parse_args()
    offered = args.tracks * args.rate
    print(f"API ingest: {args.tracks} tracks/message at {args.rate:g} Hz = {offered:,.0f} rows/s offered, "
          f"{args.seconds:g} s; {platform.node()} ({platform.machine()}), backends in turn: {', '.join(args.backend)}")
    print(f"{'backend':<12}{'measurement':<28}{'rows':>10}{'rows/s':>12}    notes")
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        server = stack.enter_context(PostgresServer(durable=True)) if "postgresql" in args.backend else None
        for backend in args.backend:
            writer = bench_writer(args.tracks, int(args.rate * args.seconds),
                                  history_fields(backend, "writer", Path(tmp), server))
            e2e = bench_end_to_end(args.tracks, args.rate, args.seconds,
                                   history_fields(backend, "e2e", Path(tmp), server))
            print(f"{backend:<12}{'writer alone (max)':<28}{writer['rows']:>10,}{writer['rows_per_s']:>12,.0f}    "
                  f"{writer['seconds']:.2f} s")
            for name, (rows, ms) in writer["reads"].items():
                print(f"{backend:<12}{'page of ' + name + ' (read)':<28}{rows:>10,}{'':>12}    {ms:.1f} ms, "
                      "from the middle of the history")
            print(f"{backend:<12}{'end to end (sustained)':<28}{e2e['rows']:>10,}{e2e['rows_per_s']:>12,.0f}    "
                  f"of {e2e['expected']:,} expected; API CPU {e2e['cpu_pct']:.0f}% of one core; "
                  f"max writer queue {e2e['max_queue']} msgs; received {e2e['received']}, "
                  f"malformed {e2e['malformed']}, writer dropped {e2e['dropped']}")


if __name__ == "__main__":
    main()

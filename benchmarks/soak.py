"""Soak: the demo (`swarmtrack up`) for N minutes at 25 fps; memory growth and lost history rows.

    .venv/bin/python benchmarks/soak.py [--minutes 10] [--warmup-s 60] [--backend onnx|classical] [--json OUT]

Runs `swarmtrack up` on its own loopback router and API port, in a temporary folder (its state
and history file there), and prints a table: each service's resident memory (VmRSS, from its PID
in the launcher's state file) at the end of the warm-up and at the end, with the growth in
between (the aim: under 5 %). Meanwhile it subscribes to the tracks topic itself, as any client
would, and finally compares what the tracker published with the API's SQLite history: every
TracksMsg with tracks must be in it, row for row (the aim: none lost). Bounded: it stops itself
after --minutes and ends only the processes it started. ``--json OUT`` also writes the table, the
counts and what ran (machine, versions, the detector's backend as the launcher set it, the command line).
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
from swarmtrack_detector.backends import parse_detector_config
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, subscribe_decoded, wait_for
from swarmtrack_shared.testing import client_session, free_port

import provenance  # benchmarks/provenance.py

log = logging.getLogger("soak")


def rss_mb(pid: int) -> float:
    """Resident memory of a process in MB (0 when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def children(state_dir: Path) -> dict[str, dict]:
    return json.loads((state_dir / "launcher.json").read_text())["children"]


def detector_backend(pid: int) -> dict | None:
    """The backend setting a detector process runs with, read from its environment (what the launcher set)."""
    try:
        env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return None
    value = next((v for k, _, v in (e.partition(b"=") for e in env) if k == b"SWARMTRACK_DETECTOR_BACKEND"), None)
    return json.loads(value) if value else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--warmup-s", type=float, default=60.0)
    parser.add_argument("--backend", choices=("onnx", "classical"), default="onnx")
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the table and what ran to this file")
    args = parser.parse_args()
    ran = provenance.start()
    logging.basicConfig(level="INFO", format="%(asctime)s soak: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per poll otherwise
    work = Path(tempfile.mkdtemp(prefix="swarmtrack-soak-"))
    router, api_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    db, state_dir = work / "history.sqlite3", work / "state"
    cmd = [sys.executable, "-m", "swarmtrack_cli.launcher", "up", "--router", router, "--api-port", str(api_port),
           "--db", str(db), "--state-dir", str(state_dir), "--backend", args.backend]
    launcher = subprocess.Popen(cmd, cwd=work, stdout=(work / "launcher.log").open("w"), stderr=subprocess.STDOUT)
    published: dict[int, int] = {}  # seq -> tracks in that TracksMsg, as a client saw them
    lock = threading.Lock()

    def on_tracks(msg: schemas.TracksMsg) -> None:
        with lock:
            published[msg.seq] = len(msg.tracks)

    try:
        base = f"http://127.0.0.1:{api_port}"
        if not wait_for(lambda: _ready(base), 180.0):
            print(f"the API did not become ready; log: {work / 'launcher.log'}", file=sys.stderr)
            return 1
        with client_session(router) as session:
            sub = subscribe_decoded(session, keys.tracks("rig0"), lambda p, a: schemas.decode(schemas.TracksMsg, p, a),
                                    on_tracks, Counters(), log, "tracks")
            log.info("warming up %.0f s", args.warmup_s)
            time.sleep(args.warmup_s)
            start = {name: rss_mb(c["pid"]) for name, c in children(state_dir).items() if c["pid"]}
            backend = next((detector_backend(c["pid"]) for name, c in children(state_dir).items()
                            if name.startswith("detector") and c["pid"]), None)
            started = time.monotonic()
            log.info("soaking %.1f min", args.minutes)
            time.sleep(args.minutes * 60)
            end = {name: rss_mb(c["pid"]) for name, c in children(state_dir).items() if c["pid"]}
            restarts = {name: c["restarts"] for name, c in children(state_dir).items()}
            soaked_s = time.monotonic() - started
            sub.undeclare()
    finally:
        launcher.send_signal(signal.SIGTERM)  # it stops its children
        try:
            launcher.wait(timeout=60)
        except subprocess.TimeoutExpired:
            launcher.kill()
    with lock:
        seen = {seq: n for seq, n in published.items() if n > 0}
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as conn:
        rows = dict(conn.execute("SELECT seq, COUNT(*) FROM track_states WHERE rig_id = 'rig0' GROUP BY seq"))
    missing_msgs = [seq for seq in seen if seq not in rows]
    missing_rows = sum(n - rows.get(seq, 0) for seq, n in seen.items() if rows.get(seq, 0) < n)

    print(f"machine: {platform.machine()}, python {platform.python_version()}, backend {args.backend}, "
          f"{args.minutes:g} min after {args.warmup_s:g} s warm-up ({soaked_s:.0f} s measured), 25 fps, 10 drones")
    print("| service | RSS after warm-up MB | RSS at the end MB | growth | restarts |\n|---|---|---|---|---|")
    services = []
    for name in sorted(start):
        growth = (end.get(name, 0.0) - start[name]) / start[name] * 100 if start[name] else float("nan")
        print(f"| {name} | {start[name]:.1f} | {end.get(name, 0.0):.1f} | {growth:+.1f} % | {restarts.get(name, 0)} |")
        services.append({"service": name, "rss_start_mb": start[name], "rss_end_mb": end.get(name, 0.0),
                         "growth_pct": growth, "restarts": restarts.get(name, 0)})
    print(f"\nTracksMsg with tracks seen by a client: {len(seen)}; in the history: {len(seen) - len(missing_msgs)}; "
          f"rows expected {sum(seen.values())}, missing {missing_rows}")
    if args.json:
        model = provenance.onnx_model(parse_detector_config(backend)) if backend else None
        provenance.write_json(args.json, {"what_ran": ran.finish(
            backend=args.backend, detector_backend_setting=backend, model=model,
            minutes=args.minutes, warmup_s=args.warmup_s, measured_s=round(soaked_s, 1), fps=25, drones=10,
            pinning="none"), "services": services, "messages_seen": len(seen),
            "messages_in_history": len(seen) - len(missing_msgs), "rows_expected": sum(seen.values()),
            "rows_missing": missing_rows})
    return 0 if not missing_msgs and not missing_rows else 1


def _ready(base: str) -> bool:
    try:
        return httpx.get(f"{base}/ready", timeout=2.0).status_code == 200 and \
            httpx.get(f"{base}/api/v1/tracks", timeout=2.0).json()["count"] > 0
    except (httpx.HTTPError, ValueError, KeyError):
        return False


if __name__ == "__main__":
    sys.exit(main())

"""Recording size: MB/s that ``swarmtrack record`` writes of the simulated rig, without raw frames
(the default) and with ``--frames``.

Usage: .venv/bin/python benchmarks/measure_recording_size.py [--seconds 20] [--scenario paper_10]

Runs ``swarmtrack up`` (the simulated rig at real time, the shipped detector) on a router of its
own on a free loopback port, waits for its first tracks, then runs ``swarmtrack record`` over
every topic for ``--seconds``, first as it is by default, then with ``--frames``, one after the
other, each in its own process. Prints each file's size over the recording time in MB/s
(1 MB = 10^6 bytes), the camera's frame rate meanwhile (its truth messages: one per frame), the
raw frames kept and the recorder's own summary line (counts, dropped). The rate of a busy
machine is lower than the rig's 25 frames/s: the size of a raw frame, printed too, scales it.
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from swarmtrack_cli.mcap_io import RecordingReader
from swarmtrack_shared import keys
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.testing import client_session, free_port

SWARMTRACK = [sys.executable, "-m", "swarmtrack_cli.launcher"]


def wait_for_tracks(endpoint: str, timeout_s: float) -> bool:
    """Whether the pipeline behind ``endpoint`` publishes tracks within ``timeout_s``."""
    seen = []
    with client_session(endpoint) as session:
        subscriber = session.declare_subscriber(keys.tracks("rig0"), lambda sample: seen.append(1))
        try:
            return wait_for(lambda: bool(seen), timeout_s, interval_s=0.2)
        finally:
            subscriber.undeclare()


def record(endpoint: str, out: Path, seconds: float, extra: list[str]) -> str:
    result = subprocess.run([*SWARMTRACK, "record", "--out", str(out), "--rig", "rig0", "--duration", str(seconds),
                             "--router", endpoint, *extra], capture_output=True, text=True, timeout=seconds + 120)
    if result.returncode != 0:
        raise RuntimeError(f"record {extra} failed:\n{result.stdout}{result.stderr}")
    return next(line for line in result.stdout.splitlines() if line.startswith("recorded "))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--scenario", default="paper_10")
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory(prefix="recording-size-") as tmp:
        work = Path(tmp)
        log = open(work / "up.log", "w")
        up = subprocess.Popen([*SWARMTRACK, "up", "--scenario", args.scenario, "--router", endpoint,
                               "--api-port", str(free_port()), "--history", str(work / "history.sqlite3"),
                               "--state-dir", str(work / "state")], stdout=log, stderr=subprocess.STDOUT,
                              env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            time.sleep(2.0)  # the launcher's router comes up first
            if not wait_for_tracks(endpoint, 180.0):
                raise RuntimeError("no tracks from `swarmtrack up` within 180 s:\n" + (work / "up.log").read_text()[-3000:])
            print(f"scenario {args.scenario}, {args.seconds:.0f} s each, every topic of rig0:")
            for name, extra in (("default (no raw frames)", []), ("--frames", ["--frames"])):
                out = work / f"{extra[0][2:] if extra else 'default'}.mcap"
                summary = record(endpoint, out, args.seconds, extra)
                held = collections.Counter()  # topic -> samples the file holds
                for channel in RecordingReader(out).channels:
                    held[channel.topic] += channel.messages
                size = out.stat().st_size
                per_frame = f", {size / held['frames'] / 1e6:.2f} MB per raw frame kept" if held["frames"] else ""
                print(f"  {name:24s} {size / 1e6 / args.seconds:7.2f} MB/s at {held['truth'] / args.seconds:.1f} "
                      f"camera frames/s, {held['frames']} raw frames kept{per_frame}\n"
                      f"    {summary}", flush=True)
        finally:
            up.terminate()
            try:
                up.wait(60)
            except subprocess.TimeoutExpired:
                up.kill()
            log.close()


if __name__ == "__main__":
    main()

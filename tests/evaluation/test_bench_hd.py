"""The HD benchmarks run, for real and small: bench_roi.py frames (the shipped model on simulator
frames, whole against ROI mode, with drones appearing) and bench_transport.py (a router, a
subscriber process, every encoding). What they measure is theirs to print; here: that they run to
the end and print a row per mode that says what it found."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run(*args: str) -> str:
    done = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_bench_roi_frames_compares_the_modes_on_the_same_frames():
    out = run("benchmarks/bench_roi.py", "frames", "--frames", "8", "--scenarios", "tracking_10", "--appearing", "2")
    rows = {line.split()[1]: line.split() for line in out.splitlines() if line.startswith("tracking_10 ")}
    assert set(rows) == {"full", "half", "roi"}
    assert float(rows["full"][5]) == 1.0 and float(rows["roi"][5]) < 1.0  # ROI tiles once the first frame guides it
    for cells in rows.values():
        assert 0.8 <= float(cells[6]) <= 1.0 and cells[8] == "2/2"  # recall; both appearing drones found


def test_bench_transport_moves_every_encoding_through_a_router():
    out = run("benchmarks/bench_transport.py", "--pairs", "4", "--scenarios", "paper_30")
    rows = [line for line in out.splitlines() if line.startswith("paper_30 ")]
    cells = [re.split(r"\s{2,}", r.strip()) for r in rows]
    assert [c[1] for c in cells] == ["16 MiB"] * 3  # the publisher's shared-memory pool: zenoh's default
    assert [c[2] for c in cells] == ["bgr8", "jpeg 90", "jpeg 75"]
    sizes = [float(c[3]) for c in cells]  # MB a pair
    assert sizes[0] == 3.84 and sizes[0] > 5 * sizes[1] > 5 * sizes[2]  # raw: two 800x800x3 images

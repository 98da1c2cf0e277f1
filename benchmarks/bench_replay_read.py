"""What reading a recording costs the replay, per frame: the MCAP records of raw stereo pairs.

Writes ``--frames`` raw frames of each scenario's simulated rig to a temporary recording (as
``bench_pipeline.py --replay`` feeds the pipeline: uncompressed), then reads every record of it
two ways, the best of ``--repeat`` passes each, and prints ms a frame:

- ``both CRCs``: ``mcap.StreamReader(validate_crcs=True)``, every chunk's CRC and the data
  section's running CRC (how ``RecordingReader.messages`` read until 2026-12-24);
- ``chunk CRCs`` (shipped): ``swarmtrack_cli.mcap_io``'s reader, each chunk's CRC before its
  records come out, not the data section's;
- ``messages``: the shipped ``RecordingReader.messages``, records decoded into bus messages.

    .venv/bin/python benchmarks/bench_replay_read.py [--scenarios hd_30 paper_30] [--frames 40] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from mcap.stream_reader import StreamReader

import provenance  # benchmarks/provenance.py


def best_ms_per_frame(read, frames: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        started = time.perf_counter()
        read()
        best = min(best, time.perf_counter() - started)
    return best / frames * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", nargs="+", default=["hd_30", "paper_30"])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    from swarmtrack_cli.mcap_io import RecordingReader, iter_records
    from swarmtrack_eval.pipeline import simulated_recording

    print(f"{provenance.cpu_model()}, load {provenance.load_1min()} | {args.frames} raw frames a recording, "
          f"uncompressed, best of {args.repeat}")
    print(f"{'scenario':<12} {'MB a pair':>9} {'both CRCs ms':>12} {'chunk CRCs ms':>13} {'messages ms':>11}")
    with tempfile.TemporaryDirectory(prefix="bench-replay-read-") as work:
        for name in args.scenarios:
            path = simulated_recording(name, Path(work) / f"{name}.mcap", args.frames)
            pair_mb = path.stat().st_size / args.frames / 1e6

            def both() -> None:
                with path.open("rb") as handle:
                    for _ in StreamReader(handle, validate_crcs=True).records:
                        pass

            def chunks() -> None:
                with path.open("rb") as handle:
                    for _ in iter_records(handle):
                        pass

            reader = RecordingReader(path)

            def messages() -> None:
                for _ in reader.messages():
                    pass

            cells = [best_ms_per_frame(read, args.frames, args.repeat) for read in (both, chunks, messages)]
            print(f"{name:<12} {pair_mb:9.2f} {cells[0]:12.2f} {cells[1]:13.2f} {cells[2]:11.2f}", flush=True)


if __name__ == "__main__":
    main()

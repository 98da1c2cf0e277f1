"""The ``record``, ``replay`` and ``info`` commands (``swarmtrack record|replay|info ...``).

    swarmtrack record --out run.mcap --topics tracks,points,truth [--rig rig0] [--duration S] \\
        [--frames] [--image-rate 10] [--no-views] [--router tcp/127.0.0.1:7447]
    swarmtrack replay run.mcap [--rate 1.0] [--topics frames] [--frames-to WORKER | --frames-to-live] \\
        [--router ...]
    swarmtrack info run.mcap

(also ``python -m swarmtrack_cli.recording ...``). The file format is in ``mcap_io``, recording in
``record``, replaying in ``replay``, the summary in ``info``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from swarmtrack_shared import schemas
from swarmtrack_shared.bus import DEFAULT_ROUTER, shm_pool_for
from swarmtrack_shared.rig import StereoRig

from .commands import client_session, run_command, stop_event
from .info import describe
from .mcap_io import COMPRESSION, RecordingReader
from .record import Recorder
from .replay import replay
from .topics import TOPICS, parse_topics


def _record(args: argparse.Namespace) -> int:
    stop = stop_event()
    session = client_session(args.router)
    try:
        recorder = Recorder(session, args.out, args.topics, rig=args.rig, compression=args.compression,
                            views=not args.no_views, frames=args.frames, image_rate_hz=args.image_rate).start()
        try:
            stop.wait(args.duration or None)  # None: until a signal
        finally:
            stats = recorder.stop()
    finally:
        session.close()
    counts = ", ".join(f"{topic} {n}" for topic, n in stats.messages.items())
    images = f", {stats.images} image(s) of the frames" if stats.images and not args.frames else ""
    print(f"recorded {counts} message(s){images} in {stats.duration_s:.1f}s to {stats.path} "
          f"({stats.bytes_written / 2**20:.1f} MiB, {stats.dropped} dropped)", flush=True)
    return 0


def _replay(args: argparse.Namespace) -> int:
    reader = RecordingReader(args.recording)  # a bad file fails before the bus is touched
    stop = stop_event()
    session = client_session(args.router, frames_pool_bytes(reader))
    try:
        stats = replay(session, reader, rate=args.rate, topics=args.topics, frames_to=args.frames_to,
                       frames_to_live=args.frames_to_live, serve_rig=not args.no_rig,
                       wait_for_detectors_s=args.wait_detectors, restamp=args.restamp,
                       max_in_flight=args.max_in_flight, stop=stop)
    finally:
        session.close()
    counts = ", ".join(f"{topic} {n}" for topic, n in stats.published.items())
    dropped = f", {stats.frames_dropped_no_worker} frame(s) with no live detector" if stats.frames_dropped_no_worker else ""
    dropped += f", {stats.frames_dropped_busy} dropped with every detector busy" if stats.frames_dropped_busy else ""
    print(f"replayed {counts} message(s) in {stats.duration_s:.1f}s{dropped}", flush=True)
    return 0


def frames_pool_bytes(reader: RecordingReader) -> int | None:
    """The shared-memory pool a replay of ``reader``'s raw frames needs, as the camera sizes its
    own (two raw pairs of its largest rig, ``bus.shm_pool_for``): with zenoh's 16 MiB, a replayed
    HD pair (12 MB) waited on the one before it and went through the TCP link. None: no frames
    (zenoh's default pool)."""
    if not any(c.topic == "frames" for c in reader.channels) or not reader.rigs:
        return None
    rigs = [StereoRig.model_validate_json(text) for text in reader.rigs.values()]
    return shm_pool_for(max(schemas.raw_pair_bytes(rig.width, rig.height) for rig in rigs))


def _info(args: argparse.Namespace) -> int:
    print(describe(args.recording))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarmtrack", description="Record bus topics to MCAP and replay them.")
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="record topics from the bus to a file")
    rec.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    rec.add_argument("--topics", type=parse_topics, default=TOPICS, help=f"comma list of {','.join(TOPICS)} (default all)")
    rec.add_argument("--rig", default="rig0", help="rig id, or '*' for every rig")
    rec.add_argument("--duration", type=float, default=0.0, help="seconds to record (0: until Ctrl-C)")
    rec.add_argument("--compression", choices=sorted(COMPRESSION), default="zstd")
    rec.add_argument("--frames", action="store_true",
                     help="also store the raw stereo frames (a few MB each), so that a replay can feed them to "
                          "detectors; without it the frames give only JPEG images")
    rec.add_argument("--image-rate", type=float, default=10.0, metavar="HZ",
                     help="JPEG images of the frames at most this often per rig (0: every frame; default 10)")
    rec.add_argument("--no-views", action="store_true",
                     help="store the samples only, without the Foxglove images, boxes and 3D scene")
    rec.add_argument("--router", default=DEFAULT_ROUTER)
    rep = sub.add_parser("replay", help="publish a recording onto the bus")
    rep.add_argument("recording", type=Path)
    rep.add_argument("--rate", type=float, default=1.0, help="1 = recorded pace, 2 = twice as fast, 0 = max")
    rep.add_argument("--topics", type=parse_topics, default=None, help="replay only these topics (default all)")
    frames = rep.add_mutually_exclusive_group()
    frames.add_argument("--frames-to", metavar="WORKER", help="send every frame to this detector worker")
    frames.add_argument("--frames-to-live", action="store_true", help="spread frames over live detector workers")
    rep.add_argument("--wait-detectors", type=float, default=10.0, help="with --frames-to-live: seconds to wait")
    rep.add_argument("--max-in-flight", type=int, default=None, metavar="N",
                     help="with --frames-to-live: drop (and announce) a frame that finds every worker holding N "
                          "unanswered, as the live camera does (its max_in_flight is 2); default: send every frame")
    rep.add_argument("--no-rig", action="store_true", help="do not serve the recorded rig on keys.rig")
    rep.add_argument("--restamp", action="store_true",
                     help="stamp each frame with the time it is published, as a live camera does (with --topics frames)")
    rep.add_argument("--router", default=DEFAULT_ROUTER)
    inf = sub.add_parser("info", help="print what a recording holds")
    inf.add_argument("recording", type=Path)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Exit status 0 on success, 2 on a bad command line, file or setting."""
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_command(parser, args, {"record": _record, "replay": _replay, "info": _info}, "recording")


if __name__ == "__main__":
    sys.exit(main())

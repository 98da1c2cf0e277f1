"""The viewer commands: ``swarmtrack foxglove | rerun | ros2-bridge`` (see each module).

    swarmtrack foxglove [--port 8765] [--host 127.0.0.1 [--allow-remote]] [--rig rig0] [--image-rate 10]
    swarmtrack rerun (--out run.rrd | --connect rerun+http://127.0.0.1:9876/proxy) [--recording run.mcap]
    swarmtrack ros2-bridge [--rig rig0] [--domain 0] [--node swarmtrack_bridge] [--namespace /]

Each reads the bus through a router (``--router``, default ``tcp/127.0.0.1:7447``) and runs until
Ctrl-C (or ``--duration`` seconds).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from swarmtrack_shared.bus import DEFAULT_ROUTER
from swarmtrack_shared.net import is_loopback

from .commands import client_session, run_command, stop_event
from .topics import parse_topics


def _foxglove(args: argparse.Namespace) -> int:
    from .foxglove_bridge import LIVE_TOPICS, FoxgloveBridge

    if not is_loopback(args.host) and not args.allow_remote:
        raise ValueError(f"refusing to serve on {args.host!r} beyond loopback without --allow-remote")
    stop = stop_event()
    session = client_session(args.router)
    try:
        with FoxgloveBridge(session, rig=args.rig, topics=args.topics or LIVE_TOPICS, host=args.host, port=args.port,
                            allow_remote=args.allow_remote, image_rate_hz=args.image_rate) as bridge:
            print(f"Foxglove: open a connection to ws://{args.host}:{bridge.port} (Ctrl-C stops)", flush=True)
            stop.wait(args.duration or None)
    finally:
        session.close()
    return 0


def _rerun(args: argparse.Namespace) -> int:
    from .rerun_log import DEFAULT_VIEWER, RERUN_TOPICS, RerunLogger, convert_recording, open_stream
    from .tap import BusTap

    connect = args.connect if args.connect is not None or args.out is not None else DEFAULT_VIEWER
    stream = open_stream(args.out, connect, allow_remote=args.allow_remote)
    try:
        if args.recording is not None:
            count = convert_recording(args.recording, stream)
            print(f"logged {count} message(s) of {args.recording} to {args.out or connect}", flush=True)
            return 0
        stop = stop_event()
        session = client_session(args.router)
        try:
            logger = RerunLogger(stream)
            with BusTap(session, RERUN_TOPICS, logger.handle, rig=args.rig, on_rig=logger.set_rig,
                        frame_rate_hz=args.image_rate):
                print(f"Rerun: logging rig {args.rig} to {args.out or connect} (Ctrl-C stops)", flush=True)
                stop.wait(args.duration or None)
        finally:
            session.close()
    finally:
        stream.flush()
        stream.disconnect()
    return 0


def _ros2(args: argparse.Namespace) -> int:
    from .ros2_bridge import Ros2Bridge

    stop = stop_event()
    session = client_session(args.router)
    try:
        with Ros2Bridge(session, rig=args.rig, domain=args.domain, node=args.node, namespace=args.namespace) as bridge:
            names = ", ".join(bridge.topics(args.rig)) if args.rig != "*" else "/swarmtrack/<rig>/tracks/{markers,poses}"
            print(f"ROS 2 (rmw_zenoh, domain {args.domain}): publishing {names} (Ctrl-C stops)", flush=True)
            stop.wait(args.duration or None)
    finally:
        session.close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarmtrack", description="Show the swarm in Foxglove, Rerun or ROS 2.")
    sub = parser.add_subparsers(dest="command", required=True)
    fox = sub.add_parser("foxglove", help="live bridge to Foxglove (WebSocket, 127.0.0.1:8765)")
    fox.add_argument("--host", default="127.0.0.1", help="address to serve on (beyond loopback needs --allow-remote)")
    fox.add_argument("--port", type=int, default=8765)
    fox.add_argument("--allow-remote", action="store_true", help="allow serving beyond loopback")
    fox.add_argument("--topics", default=None, help="comma list of frames,detections,points,tracks,truth "
                     "(default frames,detections,points,tracks)")
    fox.add_argument("--image-rate", type=float, default=10.0, help="images per second at most (0: every frame)")
    rer = sub.add_parser("rerun", help="log to Rerun: an .rrd file or a viewer on loopback")
    target = rer.add_mutually_exclusive_group()
    target.add_argument("--out", default=None, help=".rrd file to write")
    target.add_argument("--connect", default=None, help="viewer address (default rerun+http://127.0.0.1:9876/proxy)")
    rer.add_argument("--recording", default=None, help="convert this MCAP recording instead of reading the bus")
    rer.add_argument("--allow-remote", action="store_true", help="allow a viewer beyond loopback")
    rer.add_argument("--image-rate", type=float, default=10.0, help="images per second at most (0: every frame)")
    ros = sub.add_parser("ros2-bridge", help="publish tracks as ROS 2 topics (rmw_zenoh)")
    ros.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID")
    ros.add_argument("--node", default="swarmtrack_bridge", help="ROS node name")
    ros.add_argument("--namespace", default="/", help="ROS namespace of the node and its topics")
    for p in (fox, rer, ros):
        p.add_argument("--rig", default="rig0", help="rig id, or '*' for every rig")
        p.add_argument("--duration", type=float, default=0.0, help="seconds to run (0: until Ctrl-C)")
        p.add_argument("--router", default=DEFAULT_ROUTER)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Exit status 0 on success, 2 on a bad command line, file or setting."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "topics", None):
        try:
            args.topics = parse_topics(args.topics)
        except ValueError as exc:
            parser.error(str(exc))
    return run_command(parser, args, {"foxglove": _foxglove, "rerun": _rerun, "ros2-bridge": _ros2}, "viewers")


if __name__ == "__main__":
    sys.exit(main())

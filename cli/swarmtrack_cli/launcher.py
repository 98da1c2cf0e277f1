"""``swarmtrack``: run the whole system on one machine as separate local processes.

    swarmtrack up [--detectors N (default 2)] [--scenario paper_10] [--roi] [--api-port 8000] ...
    swarmtrack router [--listen tcp/127.0.0.1:7447] | swarmtrack router --host-file deploy/hosts/cpu.yaml
    swarmtrack host deploy/hosts/cpu.yaml [--set tracker.state_dir=/data]   (see swarmtrack_cli.hosts)
    swarmtrack record|replay|info ...   (see swarmtrack_cli.recording)
    swarmtrack register --reference rigA --rig-file rigB.json ...   (see swarmtrack_fusion.register_cli)

``up`` runs a zenoh router inside the launcher, starts every service as its own process (each
opens its own session: never fork after zenoh is in use), prints where the API is, and stops
them all on Ctrl-C or SIGTERM: SIGTERM to each child by PID, SIGKILL after a grace period.
A stage that exits is restarted (``supervision.Supervisor``: backoff from 0.5 s doubling to 30 s;
one that exits 5 times within 60 s stays stopped while the others go on), at once by its warm
standby where one waits (``--no-standby``: none); the children's PIDs and restart counts are in
``<state-dir>/launcher.json``. ``up`` describes its machine as one host (``local_host``, what a
host file says for ``swarmtrack host``), and the same loop (``supervision.supervise``) runs both.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
import urllib.request

from swarmtrack_api.settings import POSTGRES_SCHEMES
from swarmtrack_shared.bus import DEFAULT_ROUTER, open_router, open_session, wait_for
from swarmtrack_shared.service import stop_on_signals
from swarmtrack_shared.settings import load_mapping

from .hosts import HostConfig, HostRouter, load_host, run_host, service_processes
from .supervision import supervise

log = logging.getLogger("swarmtrack.launcher")


def default_detectors(cores: int | None = None) -> int:
    """Detector workers ``up`` starts unless told: two wherever there are two cores to share.

    Measured on 2 cores, 30 drones at 25 fps, the stereo step overlapped (bench_pipeline, 3
    rounds of 100 frames after 25 warm-up frames each, one sitting): one worker dropped 18 / 3 / 7
    frames (p95 latency 94-126 ms), two workers 0 / 0 / 1 (p95 115-198 ms): a frame that finds its
    worker busy waits for the other instead of being dropped. At 10 drones both drop none.
    """
    return 2 if (cores or os.cpu_count() or 1) >= 2 else 1


def detector_threads(detectors: int, cores: int | None = None) -> int:
    """ONNX Runtime intra-op threads for each of ``detectors`` workers on one machine.

    Every stage shares this machine's cores: half of them for the detectors' inference.
    Measured on 2 cores (bench_pipeline --threads 1 vs ONNX Runtime's default of 2, one sitting):
    the same pairs/s flat out, fewer frames dropped at 25 fps (21 vs 26 of 100) and p95 latency
    126 vs 157 ms, as the stages no longer fight for both cores.
    """
    return max(1, (cores or os.cpu_count() or 2) // 2 // detectors)


def history_setting(history: str) -> dict[str, str]:
    """The API setting of ``--history``: a PostgreSQL server's URL (db_url) or a SQLite file (db_path)."""
    if history.partition("://")[0] in POSTGRES_SCHEMES:
        return {"db_url": history}
    return {"db_path": history}


def scenario_rigs(args: argparse.Namespace) -> list[str]:
    """The rigs of ``--scenario`` when it has several (each then runs its own stages and the fusion
    joins them), else []. A real ``--source`` is one rig."""
    if args.source:
        return []
    from swarmtrack_camera.sim import load_scenario

    scenario = load_scenario(args.scenario)
    return scenario.rig_ids if scenario.rigs is not None and len(scenario.rigs) > 1 else []


# Rigs' cameras start at slightly different moments; a shared epoch this far ahead lets each be
# up before the swarm's t = 0 (a later one skips to the current frame, so all agree on every instant).
RIG_EPOCH_LEAD_S = 5.0


def local_host(args: argparse.Namespace, now: float | None = None) -> HostConfig:
    """``up``'s machine as one host of its own: every stage around the router at ``--router``;
    for a multi-rig scenario, each rig's camera, detectors, triangulator and tracker, and the fusion."""
    backend = {"type": "onnx", "model_path": args.model} if args.model else {"type": args.backend}
    rigs = scenario_rigs(args)
    if rigs and args.speed != 1.0:
        raise ValueError(f"scenario {args.scenario} has {len(rigs)} rigs: they share one real-time clock "
                         "(--speed 1 only)")
    per_rig = max(1, args.detectors // len(rigs)) if rigs else args.detectors
    if backend["type"] == "onnx":
        backend["intra_op_threads"] = detector_threads(per_rig * max(1, len(rigs)))
    detector = {"backend": backend, **({"roi": {"enabled": True}} if args.roi else {})}
    # seq_origin clock: a camera the supervisor restarts goes on above the seqs in the history.
    camera = {"scenario": args.scenario, "speed": args.speed, "max_frames": args.max_frames, "seq_origin": "clock"}
    if args.source:  # a real stereo source instead of the simulator (see swarmtrack_camera.sources)
        camera.update(source=load_mapping(args.source), rig_file=args.rig_file)
    services: dict[str, dict] = {"api": {"host": args.api_host, "port": args.api_port, **history_setting(args.history)}}
    state_dir = os.path.abspath(args.state_dir)
    if not rigs:
        services.update({"tracker": {"state_dir": state_dir}, "triangulator": {}})
        services.update({f"detector-{i}": {"service": "detector", "instance_id": f"detector-{i}", **detector}
                         for i in range(per_rig)})
        services["camera"] = camera
        return HostConfig(host="local", router=HostRouter(listen=[args.router]), services=services)
    services["fusion"] = {"rigs": rigs}
    epoch = round((time.time() if now is None else now) + RIG_EPOCH_LEAD_S, 3)
    for rig in rigs:
        services[f"tracker-{rig}"] = {"service": "tracker", "rig_id": rig, "state_dir": state_dir}
        services[f"triangulator-{rig}"] = {"service": "triangulator", "rig_id": rig}
        services.update({f"detector-{rig}-{i}": {"service": "detector", "rig_id": rig,
                                                 "instance_id": f"detector-{rig}-{i}", **detector}
                         for i in range(per_rig)})
        services[f"camera-{rig}"] = {"service": "camera", **camera, "scenario_rig": rig,
                                     "frame_clock_epoch_s": epoch}
    return HostConfig(host="local", router=HostRouter(listen=[args.router]), services=services)


def http_ok(url: str, timeout_s: float = 0.5) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as response:
            return response.status == 200
    except OSError:
        return False


def announce_when_up(api_url: str, within_s: float = 120.0) -> None:
    """Say where the API is once it answers (in a thread of its own, beside the supervision)."""
    if wait_for(lambda: http_ok(f"{api_url}/health"), within_s, 0.1):
        print(f"swarmtrack is up: API at {api_url} (tracks: {api_url}/api/v1/tracks, docs: {api_url}/docs). "
              "Ctrl-C stops everything.", flush=True)


def up(args: argparse.Namespace) -> int:
    try:
        config = local_host(args)
    except ValueError as exc:  # a scenario that does not load, or a multi-rig one off real time
        print(f"swarmtrack up: {exc}", file=sys.stderr)
        return 2
    children = service_processes(config, standby=args.standby)
    os.makedirs(args.state_dir, exist_ok=True)
    router = open_session(config.router_settings())
    try:
        threading.Thread(target=announce_when_up, args=(f"http://{args.api_host}:{args.api_port}",),
                         name="announce", daemon=True).start()
        return supervise(children, log, state_file=os.path.join(args.state_dir, "launcher.json"))
    finally:
        router.close()


def router_main(args: argparse.Namespace) -> int:
    stop = stop_on_signals()
    if args.host_file:
        settings = load_host(args.host_file).router_settings()
        router = open_session(settings)
        args.listen = settings.listen
    else:
        router = open_router(args.listen, allow_remote=args.allow_remote)
    print(f"zenoh router listening on {', '.join(args.listen)}", flush=True)
    stop.wait()
    router.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in {"record", "replay", "info"}:
        from . import recording

        return recording.main(argv)
    if argv and argv[0] in {"foxglove", "rerun", "ros2-bridge"}:
        from . import viewers

        return viewers.main(argv)
    if argv and argv[0] == "register":
        from swarmtrack_fusion import register_cli

        return register_cli.main(argv[1:])
    parser = argparse.ArgumentParser(prog="swarmtrack", description="Run swarmtrack on this machine.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, text in (("record", "record bus topics to an MCAP file"), ("replay", "replay an MCAP recording"),
                       ("info", "summarise an MCAP recording"), ("foxglove", "live bridge to Foxglove"),
                       ("rerun", "log to Rerun (.rrd or viewer)"), ("ros2-bridge", "tracks as ROS 2 topics (rmw_zenoh)"),
                       ("register", "a rig's pose from the tracks it shares with another rig")):
        sub.add_parser(name, help=f"{text} (see 'swarmtrack {name} --help')")
    p_up = sub.add_parser("up", help="run router and every service on this machine")
    p_up.add_argument("--detectors", type=int, default=None,
                      help="detector workers sharing the frames (default: 2 on a machine with 2 or more cores, else 1)")
    p_up.add_argument("--scenario", default="paper_10", help="bundled scenario name or YAML path")
    p_up.add_argument("--backend", choices=("onnx", "classical"), default="onnx",
                      help="detection backend: the shipped ONNX model (default) or the classical OpenCV one")
    p_up.add_argument("--model", default=None, help="another ONNX model (YOLOv6/v8/YOLO11 export) for the detectors")
    p_up.add_argument("--roi", action="store_true",
                      help="detectors in ROI mode: regions around the recent detections plus a discovery band a frame "
                      "(for HD cameras: docs/hd.md)")
    p_up.add_argument("--source", default=None,
                      help="real stereo source config (JSON/YAML: video_pair, side_by_side, image_folders, live)")
    p_up.add_argument("--rig-file", default=None, help="rig of the --source (default: its calibration)")
    p_up.add_argument("--router", default=DEFAULT_ROUTER, help="router endpoint (loopback)")
    p_up.add_argument("--api-host", default="127.0.0.1")
    p_up.add_argument("--api-port", type=int, default=8000)
    p_up.add_argument("--history", "--db", dest="history", default="swarmtrack-history.sqlite3",
                      help="the history: a SQLite file (default swarmtrack-history.sqlite3), or a PostgreSQL "
                           "server, postgresql://user:password@host:port/db")
    p_up.add_argument("--state-dir", default="swarmtrack-state",
                      help="the tracker's id ledger: track ids go on across runs, as the history does")
    p_up.add_argument("--speed", type=float, default=1.0,
                      help="simulation speed: 1 = real time; 0 = as fast as the detectors go, no frame dropped")
    p_up.add_argument("--max-frames", type=int, default=0, help="stop after N frames (0: run until Ctrl-C)")
    p_up.add_argument("--standby", action=argparse.BooleanOptionalAction, default=True,
                      help="keep a warm spare process per stage that takes over at once when it exits "
                           "(costs each stage's imports again in memory; see docs/deployment.md, Recovery)")
    p_router = sub.add_parser("router", help="run a zenoh router alone")
    p_router.add_argument("--listen", action="append", default=None)
    p_router.add_argument("--allow-remote", action="store_true", help="allow listening beyond loopback")
    p_router.add_argument("--host-file", default=None,
                          help="a host file (deploy/hosts/*.yaml): its router's endpoints and link settings")
    p_host = sub.add_parser("host", help="run one host of a multi-host deployment: its router and services")
    p_host.add_argument("host_file", help="the host file, e.g. deploy/hosts/cpu.yaml")
    p_host.add_argument("--set", action="append", default=[], metavar="SERVICE.KEY=VALUE",
                        help="override a service's setting (VALUE as JSON where it parses)")
    p_host.add_argument("--state-file", default=None,
                        help="where the PIDs and restart counts go (default swarmtrack-host-<host>.json)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=os.environ.get("SWARMTRACK_LOG_LEVEL", "INFO").upper(),
                        format="%(asctime)s %(levelname)s launcher: %(message)s")
    if args.command == "up":
        args.detectors = default_detectors() if args.detectors is None else args.detectors
        if args.detectors < 1:
            parser.error("--detectors must be >= 1")
        return up(args)
    if args.command == "host":
        try:
            return run_host(args.host_file, args.set, args.state_file, log)
        except (OSError, ValueError) as exc:  # pydantic's ValidationError is a ValueError
            print(f"swarmtrack host: {args.host_file}: {exc}", file=sys.stderr)
            return 2
    args.listen = args.listen or [DEFAULT_ROUTER]
    return router_main(args)


if __name__ == "__main__":
    sys.exit(main())

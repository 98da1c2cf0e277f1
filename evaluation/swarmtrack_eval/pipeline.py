"""Runs the real services as separate processes over a real zenoh router, and records the output.

    with Pipeline("paper_10", workdir=tmp, max_frames=150) as run:
        run.wait_for_camera()
        ...query the API at run.api_url...
    score_tracking(run.recorder.truth, run.recorder.tracks)

Nothing here calls the services' functions directly: frames, detections, points and tracks all
travel over the bus exactly as in a deployment.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from swarmtrack_cli.processes import ServiceProcess, service_env, stop_all
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.testing import client_session, free_port, local_router

from .recorder import Recorder

log = logging.getLogger("swarmtrack.eval")


class Pipeline:
    def __init__(self, scenario: str, workdir: Path, *, max_frames: int, detectors: int = 1,
                 backend: dict | None = None, speed: float = 1.0, with_api: bool = False,
                 tracker: dict | None = None, camera_extra: dict | None = None, detector_extra: dict | None = None,
                 rig_id: str = "rig0", replay: Path | None = None, replay_max_in_flight: int | None = None) -> None:
        """``replay``: a recording of frames (``swarmtrack record --frames``, or
        :func:`simulated_recording`) fed by ``swarmtrack replay --restamp`` at ``speed`` instead of
        the camera: the system as a real camera's recording drives it, with no render cost.
        ``replay_max_in_flight``: its ``--max-in-flight`` (2: the live camera's policy; None: every
        frame sent)."""
        self.scenario, self.workdir, self.max_frames = scenario, Path(workdir), max_frames
        self.replay, self.replay_max_in_flight = replay, replay_max_in_flight
        self.detectors, self.backend, self.speed, self.with_api = detectors, backend, speed, with_api
        self.tracker, self.camera_extra, self.rig_id = tracker, camera_extra or {}, rig_id
        self.detector_extra = detector_extra or {}
        self.processes: list[ServiceProcess] = []
        self.api_url: str | None = None
        self.recorder: Recorder | None = None
        self.wall_s = 0.0

    def __enter__(self) -> "Pipeline":
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._router_cm = local_router()
        endpoint = self._router_cm.__enter__()
        self._session_cm = client_session(endpoint)
        session = self._session_cm.__enter__()
        self.recorder = Recorder(session, self.rig_id)
        stats = {"stats_interval_s": 0}
        rig = {"rig_id": self.rig_id}

        def proc(name: str, module: str, prefix: str, **values) -> None:
            env = service_env(prefix, endpoint, **values)
            self.processes.append(ServiceProcess(name, module, env, self.workdir / f"{name}.log").start())

        if self.with_api:
            port = free_port()
            self.api_url = f"http://127.0.0.1:{port}"
            proc("api", "swarmtrack_api", "API", port=port, db_path=str(self.workdir / "history.sqlite3"))
        proc("tracker", "swarmtrack_tracker", "TRACKER", tracker=self.tracker, **rig, **stats)
        proc("triangulator", "swarmtrack_triangulator", "TRIANGULATOR", **rig, **stats)
        for i in range(self.detectors):
            proc(f"detector-{i}", "swarmtrack_detector", "DETECTOR", instance_id=f"detector-{i}",
                 backend=self.backend, **{**rig, **stats, **self.detector_extra})
        # The camera waits for a detector, not for the stages after it: started before them (each
        # process takes seconds to import on a busy host), it would send frames nobody takes on,
        # and a lossless run would lose its first frames (up to 27 of 200 were lost that way).
        try:
            self._wait_for_stages(session, {"triangulator", "tracker"}, self.STAGE_TIMEOUT_S)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        self._started = time.monotonic()
        if self.replay is not None:
            argv = ["-m", "swarmtrack_cli.recording", "replay", str(self.replay), "--rate", str(self.speed),
                    "--topics", "frames", "--frames-to-live", "--restamp", "--wait-detectors", "60",
                    "--router", endpoint]
            if self.replay_max_in_flight is not None:
                argv += ["--max-in-flight", str(self.replay_max_in_flight)]
            self.processes.append(ServiceProcess("replay", "swarmtrack_cli.recording", {}, self.workdir / "replay.log",
                                                 argv=argv).start())
            return self
        proc("camera", "swarmtrack_camera", "CAMERA", scenario=self.scenario, speed=self.speed,
             max_frames=self.max_frames, wait_for_detectors_s=60, **{**stats, **self.camera_extra})
        return self

    STAGE_TIMEOUT_S = 60.0

    def _wait_for_stages(self, session, services: set[str], timeout_s: float) -> None:
        """Wait until each of ``services`` has declared its ``keys.stage_alive`` token (it is
        subscribed to its input); RuntimeError with the stages' logs if one does not within
        ``timeout_s``."""
        def subscribed() -> bool:
            found = {keys.service_of_stage_key(reply.ok.key_expr)
                     for reply in session.liveliness().get(keys.stages_alive(self.rig_id), timeout=1.0) if reply.ok}
            return services <= found
        if not wait_for(subscribed, timeout_s, interval_s=0.1):
            raise RuntimeError(f"{sorted(services)} not all subscribed after {timeout_s:.0f}s:\n{self.logs()}")

    @property
    def camera(self) -> ServiceProcess:
        """The frames' source: the camera, or the replay."""
        return self.processes[-1]

    def wait_for_camera(self, timeout_s: float = 300.0) -> None:
        """Wait until the camera has sent its frames and the last tracks have come through."""
        if not wait_for(lambda: not self.camera.running(), timeout_s, interval_s=0.1):
            raise TimeoutError(f"camera still running after {timeout_s}s:\n{self.camera.output()[-2000:]}")
        self.wall_s = time.monotonic() - self._started
        if self.camera.returncode != 0:
            raise RuntimeError(f"camera failed ({self.camera.returncode}):\n{self.camera.output()[-3000:]}")
        last = self.max_frames - 1
        # The tail drains through the stages; a last frame that never comes shows in the run's score
        # (frames_undetected and dropped_by_reason say where it went).
        if not wait_for(lambda: last in self.recorder.tracks, 10.0):
            log.warning("%s: no tracks for the last frame (seq %d) 10 s after the camera ended", self.scenario, last)
        time.sleep(0.3)

    def logs(self) -> str:
        return "\n".join(f"--- {p.name} (exit {p.returncode})\n{p.output()[-1500:]}" for p in self.processes)

    def __exit__(self, *exc) -> None:
        stop_all(self.processes)
        self.recorder.close()
        self._session_cm.__exit__(None, None, None)
        self._router_cm.__exit__(None, None, None)


def simulated_recording(scenario: str, path: Path, frames: int, worker: str = "detector-0", start_s: float = 0.0,
                        compression: str = "none") -> Path:
    """A recording of ``frames`` raw frames of ``scenario``'s simulated rig at its fps, as
    ``swarmtrack record --frames --compression none`` writes a camera's (the rig in its metadata,
    each frame received at its capture time, ``start_s`` + seq / fps), for ``swarmtrack replay`` to
    feed a pipeline. Uncompressed by default: the replay stands in for a camera, and decompressing
    every raw HD pair would cost it more CPU than a camera spends on a frame."""
    from swarmtrack_camera.providers import SimulatedProvider
    from swarmtrack_cli.mcap_io import RecordingWriter

    provider = SimulatedProvider(scenario)
    rig, key = provider.rig, keys.frames(provider.rig.rig_id, worker)
    writer = RecordingWriter(path, compression)
    writer.open({"rig": rig.rig_id, "topics": "frames", "schema_version": str(schemas.SCHEMA_VERSION),
                 "started_at": "simulated", "zenoh": "none"})
    try:
        for _ in range(frames):
            frame = provider.next_frame()
            capture_s = start_s + frame.seq * provider.frame_interval_s
            payload, attachment = schemas.encode_frame(
                {"rig_id": rig.rig_id, "seq": frame.seq, "capture_time_s": capture_s, "producer": "simulated"},
                frame.left, frame.right)
            writer.add("frames", key, int(round(capture_s * 1e9)), payload, attachment)
        writer.finish({rig.rig_id: rig.model_dump_json()})
    except BaseException:
        writer.close()
        raise
    return path

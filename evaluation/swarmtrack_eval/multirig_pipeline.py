"""Several rigs' pipelines and the fusion, as separate processes over one real zenoh router.

    with MultiRigPipeline("crisscross_2rigs", workdir=tmp, max_frames=150) as run:
        run.wait_for_cameras()
        run.world.tracks  # the fused TracksMsg, by seq (capture time in ms)

Each rig runs its own camera (one rig of the scenario), detector, triangulator and tracker; the
fusion stage joins them. The cameras share a frame-clock epoch, so frame k of every rig is the same
instant with the same capture time, whichever camera started first. Lossless by default: each
camera waits for its detector, so on a busy machine one rig's points of an instant may come
seconds after another's; give the fusion a ``max_wait_s`` to match (``fusion_extra``).
"""

from __future__ import annotations

import time
from pathlib import Path

from swarmtrack_camera.sim import load_scenario
from swarmtrack_cli.processes import ServiceProcess, service_env, stop_all
from swarmtrack_shared import keys
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.testing import client_session, free_port, local_router

from .recorder import Recorder

# The cameras start once every other stage is up, and have started within this on a loaded 2-core
# box (a camera's imports and session took up to 5 s there).
EPOCH_LEAD_S = 8.0


class MultiRigPipeline:
    def __init__(self, scenario: str, workdir: Path, *, max_frames: int, backend: dict | None = None,
                 speed: float = 0.5, with_api: bool = False, lossless: bool = True, world_id: str = "world",
                 fusion_extra: dict | None = None) -> None:
        self.scenario, self.workdir, self.max_frames = scenario, Path(workdir), max_frames
        self.rigs = load_scenario(scenario).rig_ids
        self.backend, self.speed, self.with_api, self.lossless = backend, speed, with_api, lossless
        self.world_id, self.fusion_extra = world_id, fusion_extra or {}
        self.processes: list[ServiceProcess] = []
        self.cameras: dict[str, ServiceProcess] = {}
        self.recorders: dict[str, Recorder] = {}
        self.api_url: str | None = None
        self.epoch_s = 0.0
        self._endpoint = ""

    @property
    def world(self) -> Recorder:
        return self.recorders[self.world_id]

    def _proc(self, name: str, module: str, prefix: str, **values) -> ServiceProcess:
        stats = {} if prefix == "API" else {"stats_interval_s": 0}
        env = service_env(prefix, self._endpoint, **stats, **values)
        process = ServiceProcess(name, module, env, self.workdir / f"{name}.log").start()
        self.processes.append(process)
        return process

    def __enter__(self) -> MultiRigPipeline:
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._router_cm = local_router()
        self._endpoint = self._router_cm.__enter__()
        self._session_cm = client_session(self._endpoint)
        session = self._session_cm.__enter__()
        self.recorders = {rig: Recorder(session, rig) for rig in [*self.rigs, self.world_id]}
        try:
            if self.with_api:
                port = free_port()
                self.api_url = f"http://127.0.0.1:{port}"
                self._proc("api", "swarmtrack_api", "API", port=port, db_path=str(self.workdir / "history.sqlite3"))
            self._proc("fusion", "swarmtrack_fusion", "FUSION", world_id=self.world_id, rigs=self.rigs,
                       **self.fusion_extra)
            for rig in self.rigs:
                self._proc(f"tracker-{rig}", "swarmtrack_tracker", "TRACKER", rig_id=rig)
                self._proc(f"triangulator-{rig}", "swarmtrack_triangulator", "TRIANGULATOR", rig_id=rig)
                self._proc(f"detector-{rig}", "swarmtrack_detector", "DETECTOR", rig_id=rig,
                           instance_id=f"detector-{rig}", backend=self.backend)
            self._wait_for_stages(session)
            self.epoch_s = round(time.time() + EPOCH_LEAD_S, 3)
            for rig in self.rigs:
                self.start_camera(rig)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _wait_for_stages(self, session, timeout_s: float = 90.0) -> None:
        """Until every rig's triangulator, tracker and detector and the fusion hold their liveliness
        tokens (the cameras then start on a clock every stage is ready for)."""
        def alive(selector: str) -> list[str]:
            return [str(r.ok.key_expr) for r in session.liveliness().get(selector, timeout=1.0) if r.ok]

        def ready() -> bool:
            if "fusion" not in {keys.service_of_stage_key(k) for k in alive(keys.stages_alive(self.world_id))}:
                return False
            return all({"triangulator", "tracker"} <= {keys.service_of_stage_key(k) for k in alive(keys.stages_alive(rig))}
                       and alive(keys.detectors_alive(rig)) for rig in self.rigs)
        if not wait_for(ready, timeout_s, interval_s=0.2):
            raise RuntimeError(f"the stages were not all up after {timeout_s:.0f}s:\n{self.logs()}")

    def start_camera(self, rig: str) -> ServiceProcess:
        """Start rig ``rig``'s camera on the shared frame clock."""
        self.cameras[rig] = self._proc(
            f"camera-{rig}", "swarmtrack_camera", "CAMERA", scenario=self.scenario, scenario_rig=rig,
            speed=self.speed, lossless=self.lossless, max_frames=self.max_frames, wait_for_detectors_s=60,
            frame_clock_epoch_s=self.epoch_s)
        return self.cameras[rig]

    def process(self, name: str) -> ServiceProcess:
        """The stage called ``name`` (e.g. ``triangulator-rig1``), to kill or restart it."""
        return next(p for p in self.processes if p.name == name)

    def wait_for_cameras(self, timeout_s: float = 300.0) -> None:
        """Wait until every camera has sent its frames and the world tracks of the last instant are in."""
        if not wait_for(lambda: not any(c.running() for c in self.cameras.values()), timeout_s, interval_s=0.1):
            raise TimeoutError(f"cameras still running after {timeout_s}s:\n{self.logs()}")
        failed = {rig: c.returncode for rig, c in self.cameras.items() if c.returncode != 0}
        if failed:
            raise RuntimeError(f"cameras failed {failed}:\n{self.logs()}")
        last_t = self.epoch_s + (self.max_frames - 1) / load_scenario(self.scenario).fps
        wait_for(lambda: any(m.capture_time_s >= last_t - 1e-3 for m in list(self.world.tracks.values())), 10.0)
        time.sleep(0.3)

    def logs(self) -> str:
        return "\n".join(f"--- {p.name} (exit {p.returncode})\n{p.output()[-1500:]}" for p in self.processes)

    def __exit__(self, *exc) -> None:
        stop_all(self.processes)
        for recorder in self.recorders.values():
            recorder.close()
        self._session_cm.__exit__(None, None, None)
        self._router_cm.__exit__(None, None, None)


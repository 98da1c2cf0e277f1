"""Camera service settings (env prefix SWARMTRACK_CAMERA_)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from swarmtrack_shared.bus import BusSettings
from swarmtrack_shared.schemas import Id

from .sources import LiveStereoConfig, SourceConfig

LIVE_ACK_TIMEOUT_S, LOSSLESS_ACK_TIMEOUT_S = 2.0, 30.0  # see CameraSettings.ack_timeout


class CameraSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SWARMTRACK_CAMERA_", env_nested_delimiter="__",
                                      extra="forbid")

    bus: BusSettings = Field(default_factory=BusSettings)
    instance_id: Id | None = None
    scenario: str = Field("paper_10", description="a bundled scenario name or a path to a scenario YAML")
    scenario_rig: Id | None = Field(None, description="which rig of a multi-rig scenario this camera runs "
                                    "(its `rigs` list); unset: the first")
    # A real source replaces the simulator, e.g. SWARMTRACK_CAMERA_SOURCE='{"type": "video_pair",
    # "left": "l.mp4", "right": "r.mp4", "calibration": "rig.yaml"}' (see swarmtrack_camera.sources).
    # File sources are paced by ``speed`` on their media time (leave the source's own ``realtime``
    # off), live cameras deliver as they grab; a file source's end ends the service (status 0).
    source: SourceConfig | None = Field(None, description="real frame-pair source; unset: the simulator")
    rig_file: Path | None = Field(None, description="StereoRig JSON/YAML of the source (calibrate --rig-out); "
                                  "unset: the rectified rig of source.calibration, id rig0, at the origin")
    speed: float = Field(1.0, ge=0.0, description="1 = real time, 2 = twice as fast, 0 = as fast as the detectors "
                         "take frames")
    lossless: bool | None = Field(None, description="wait for a free detector and publish frames reliably instead "
                                  "of dropping them, and skip none when behind the frame clock; unset: on when "
                                  "unpaced (speed 0); not for live cameras")
    max_frames: int = Field(0, ge=0, description="stop after this many frames of the source, frames skipped "
                            "unrendered (camera_behind) included (0: run until stopped)")
    # Benchmarks of what a camera that renders nothing costs (a real camera, a replay): the first N
    # frames are rendered before the frame clock starts, so the loop only hands them out.
    prerender_frames: int = Field(0, ge=0, description="simulator: render this many frames before starting "
                                  "(held in memory: 12 MB a 1920x1080 pair), then hand them out unrendered")
    encoding: Literal["bgr8", "jpeg"] = "bgr8"
    jpeg_quality: int = Field(90, ge=10, le=100)
    # 2: one frame detected while the next waits, so the detector never idles on a round trip;
    # more only adds frames that wait in flight (latency) when the detector falls behind.
    max_in_flight: int = Field(2, ge=1, description="frames a detector may hold unacknowledged")
    ack_timeout_s: float | None = Field(None, gt=0, description="a frame unanswered this long is counted lost "
                                        "(frames.ack_expired) and announced as dropped; unset: 2 s live, 30 s "
                                        "lossless")
    leave_grace_s: float = Field(0.5, ge=0, description="a detector whose token went may still answer the "
                                 "frames it held this long (a clean leave finishes them); then they are "
                                 "counted (frames.lost_with_worker) and announced as dropped")
    # "clock": seq of the first frame = wall-clock milliseconds since the Unix epoch at start, then
    # +1 a frame. Below 1,000 frames/s a run never catches up with the clock, so a restarted camera's
    # seqs lie above every seq of its earlier runs (the history is keyed by rig, track and seq),
    # with no state file to keep. "zero": 0, 1, 2 ... each run (tests, evaluation, recordings).
    seq_origin: Literal["zero", "clock"] = Field("zero", description="where frame seqs start: 0, or the "
                                                 "wall clock in ms (never repeats across restarts)")
    # Several simulated rigs on one swarm agree on capture times only if they agree on when the
    # scenario starts: the launcher hands every rig's camera the same epoch.
    frame_clock_epoch_s: float | None = Field(None, gt=0, description="simulator, paced: the wall-clock time "
                                              "(Unix s) of the scenario's t = 0 (capture time = it + t), shared "
                                              "by the rigs of one swarm; unset: the first frame's send time")
    wait_for_detectors_s: float = Field(10.0, ge=0, description="how long to wait for a first detector")
    publish_truth: bool = Field(True, description="simulator only: real sources have no truth")
    stats_interval_s: float = Field(10.0, ge=0)

    @model_validator(mode="after")
    def _rig_file_needs_a_source(self) -> "CameraSettings":
        if self.rig_file is not None and self.source is None:
            raise ValueError("rig_file describes a real source; the simulator's rig comes from its scenario")
        if self.source is not None and self.rig_file is None and self.source.calibration is None:
            raise ValueError("a source needs rig_file or source.calibration: the triangulator needs its geometry")
        if self.frame_clock_epoch_s is not None and (self.source is not None or self.speed <= 0):
            raise ValueError("frame_clock_epoch_s: only for the simulator, paced (speed > 0)")
        if self.prerender_frames and self.source is not None:
            raise ValueError("prerender_frames: only for the simulator (a source's frames are not rendered)")
        if self.lossless and isinstance(self.source, LiveStereoConfig):
            raise ValueError("lossless: a live camera does not wait for the detectors (its frames would go stale)")
        return self

    @property
    def ack_timeout(self) -> float:
        """Live, a frame late by 2 s is stale anyway. Lossless, a detector slowed by a busy host
        still answers, and a frame expired there would be scored as dropped: wait for it."""
        if self.ack_timeout_s is not None:
            return self.ack_timeout_s
        return LOSSLESS_ACK_TIMEOUT_S if self.lossless_delivery else LIVE_ACK_TIMEOUT_S

    @property
    def lossless_delivery(self) -> bool:
        """Files and the simulator can wait for the detectors; a live camera cannot."""
        if self.lossless is not None:
            return self.lossless
        return self.speed == 0 and not isinstance(self.source, LiveStereoConfig)

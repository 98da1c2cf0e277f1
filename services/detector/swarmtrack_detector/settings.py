"""Detector service settings (env prefix SWARMTRACK_DETECTOR_)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from swarmtrack_shared.bus import BusSettings
from swarmtrack_shared.schemas import Id

from .backends import DetectorConfig, OnnxConfig
from .roi import RoiSettings


class DetectorSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SWARMTRACK_DETECTOR_", env_nested_delimiter="__",
                                      extra="forbid")

    bus: BusSettings = Field(default_factory=BusSettings)
    rig_id: Id = "rig0"
    instance_id: Id | None = Field(None, description="worker id on the bus; default: detector-<host>-<pid>")
    # Default: swarmtrack's own trained model (see training/README.md); {"type": "classical"} is the
    # OpenCV contour detector of the paper's first experiment.
    backend: DetectorConfig = Field(default_factory=OnnxConfig)
    measure_disparity: bool = Field(True, description="measure each left box's sub-pixel disparity by matching "
                                "its object pixels in the right image (the triangulator's depth)")
    # left_only: the CNN (or classical) pass runs on the left image alone; each left box's partner
    # in the right image is found along its epipolar rows by the disparity measurement (half
    # the detector's work). both: the paper's two-view detection, both images through the backend.
    stereo_mode: Literal["left_only", "both"] = Field(
        "left_only", description="left_only: detect in the left image and find each box's right partner by "
        "its measured disparity; both: detect in both views (the paper's)")
    # Just under where true matches end on the simulator (figures: docs/tuning-classical.md).
    max_match_residual: float = Field(0.35, gt=0, description="left_only: a box whose best match in the right "
                                      "image leaves an RMS residual above this fraction of the object's darkness "
                                      "gets no right partner")
    disparity_search_px: tuple[float, float] = Field((2.0, 200.0), description="disparities searched (px)")
    # The CNN pass (ONNX Runtime, which releases the GIL) and the stereo matching each take a core
    # for a while; overlapping them lets a worker take a frame every max(model, matching) instead
    # of every model + matching, on a machine whose other core the camera and the rest share.
    overlap_stereo: bool = Field(True, description="match frame n's boxes in the right image (and publish) on a "
                                 "second thread while the backend runs frame n+1; results stay in order")
    # A frame costs what its drones need, not what its pixels do (swarmtrack_detector.roi): tiles
    # around the recent detections plus one discovery band a frame. For HD frames; off by default.
    roi: RoiSettings = Field(default_factory=RoiSettings)
    preview_interval_s: float = Field(0.5, ge=0, description="publish a JPEG preview this often (0: never)")
    inbox_size: int = Field(4, ge=1, description="frames held while busy; the oldest is dropped beyond")
    drain_timeout_s: float = Field(2.0, ge=0, description="on stop, time to finish frames already received")
    stats_interval_s: float = Field(10.0, ge=0)

    @field_validator("backend", mode="before")
    @classmethod
    def _settings_without_a_type_are_the_default_backends(cls, value):
        # SWARMTRACK_DETECTOR_BACKEND__MERGE_NESTED=false arrives as {"merge_nested": "false"}, no
        # "type": it overrides a setting of the default backend (onnx), it does not pick another.
        if isinstance(value, dict) and "type" not in value:
            return {"type": OnnxConfig().type, **value}
        return value

    @model_validator(mode="after")
    def _left_only_needs_disparities(self) -> "DetectorSettings":
        if self.stereo_mode == "left_only" and not self.measure_disparity:
            raise ValueError("stereo_mode left_only finds right boxes by measuring disparities: "
                             "it needs measure_disparity")
        if self.roi.enabled and self.stereo_mode != "left_only":
            raise ValueError("roi.enabled detects the left image in tiles and finds the right boxes by disparity: "
                             "it needs stereo_mode left_only")
        return self

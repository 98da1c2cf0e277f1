"""Detector service settings (env prefix SWARMTRACK_DETECTOR_)."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from swarmtrack_shared.bus import BusSettings
from swarmtrack_shared.schemas import Id

from .backends import DetectorConfig, OnnxConfig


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
    disparity_search_px: tuple[float, float] = Field((2.0, 200.0), description="disparities searched (px)")
    preview_interval_s: float = Field(0.5, ge=0, description="publish a JPEG preview this often (0: never)")
    inbox_size: int = Field(4, ge=1, description="frames held while busy; the oldest is dropped beyond")
    drain_timeout_s: float = Field(2.0, ge=0, description="on stop, time to finish frames already received")
    stats_interval_s: float = Field(10.0, ge=0)

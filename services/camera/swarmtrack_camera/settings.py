"""Camera service settings (env prefix SWARMTRACK_CAMERA_)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from swarmtrack_shared.bus import BusSettings


class CameraSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SWARMTRACK_CAMERA_", env_nested_delimiter="__",
                                      extra="forbid")

    bus: BusSettings = Field(default_factory=BusSettings)
    instance_id: str | None = Field(None, pattern=r"^[A-Za-z0-9_-]{1,64}$")
    scenario: str = Field("paper_10", description="a bundled scenario name or a path to a scenario YAML")
    speed: float = Field(1.0, ge=0.0, description="1 = real time, 2 = twice as fast, 0 = as fast as possible")
    max_frames: int = Field(0, ge=0, description="stop after this many frames (0: run until stopped)")
    encoding: Literal["bgr8", "jpeg"] = "bgr8"
    jpeg_quality: int = Field(90, ge=10, le=100)
    max_in_flight: int = Field(2, ge=1, description="frames a detector may hold unacknowledged")
    ack_timeout_s: float = Field(2.0, gt=0)
    wait_for_detectors_s: float = Field(10.0, ge=0, description="how long to wait for a first detector")
    publish_truth: bool = True
    stats_interval_s: float = Field(10.0, ge=0)

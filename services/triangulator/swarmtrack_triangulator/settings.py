"""Triangulator service settings (env prefix SWARMTRACK_TRIANGULATOR_)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from swarmtrack_shared.bus import BusSettings
from swarmtrack_shared.schemas import Id

from .core import StereoMatchConfig


class TriangulatorSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SWARMTRACK_TRIANGULATOR_", env_nested_delimiter="__",
                                      extra="forbid")

    bus: BusSettings = Field(default_factory=BusSettings)
    rig_id: Id = "rig0"
    instance_id: Id | None = None
    rig_file: Path | None = Field(None, description="StereoRig JSON/YAML; default: ask the camera")
    rig_query_timeout_s: float = Field(30.0, gt=0)
    matching: StereoMatchConfig = Field(default_factory=StereoMatchConfig)
    inbox_size: int = Field(256, ge=1)
    stats_interval_s: float = Field(10.0, ge=0)

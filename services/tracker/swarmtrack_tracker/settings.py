"""Tracker service settings (env prefix SWARMTRACK_TRACKER_)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from swarmtrack_shared.bus import BusSettings
from swarmtrack_shared.schemas import Id

from .core import TrackerConfig


class TrackerSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SWARMTRACK_TRACKER_", env_nested_delimiter="__",
                                      extra="forbid")

    bus: BusSettings = Field(default_factory=BusSettings)
    rig_id: Id = "rig0"
    instance_id: Id | None = None
    tracker: TrackerConfig = Field(default_factory=TrackerConfig)
    reorder_window: int = Field(8, ge=1, description="frames held to restore seq order")
    reorder_timeout_s: float = Field(0.25, ge=0, description="longest wait for a missing frame")
    restart_after_s: float = Field(2.0, gt=0, description="capture time going back more than this "
                                   "means the camera restarted: tracks start over")
    state_dir: Path | None = Field(None, description="where the track id ledger lives, so that ids go on "
                                   "after a restart instead of being reused; unset: ids start at 1 each run")
    inbox_size: int = Field(256, ge=1)
    stats_interval_s: float = Field(10.0, ge=0)

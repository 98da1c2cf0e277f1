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
    snapshot_interval_s: float = Field(0.5, gt=0, description="with state_dir: how often the live tracks are "
                                       "written to a snapshot, so a restarted tracker keeps their ids")
    # 10 s: a restart on the loaded 2-core machine took up to 10 s; older, the drones have moved on.
    snapshot_max_age_s: float = Field(10.0, ge=0, description="a snapshot older than this at start is ignored "
                                      "(the drones have moved on): the tracker starts empty, new ids as ever")
    # 30 s at 25 fps: an API (or any AdvancedSubscriber) down for up to 30 s gets every TracksMsg
    # published meanwhile when it comes back. Memory: about 5 kB per 10-drone message, ~4 MB here.
    history_samples: int = Field(750, ge=1, description="TracksMsg kept for subscribers that missed them "
                                 "(zenoh AdvancedPublisher cache): outage covered = this / frame rate")
    inbox_size: int = Field(256, ge=1)
    stats_interval_s: float = Field(10.0, ge=0)

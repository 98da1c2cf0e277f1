"""Fusion service settings (env prefix SWARMTRACK_FUSION_)."""

from __future__ import annotations

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from swarmtrack_shared.bus import BusSettings
from swarmtrack_shared.schemas import Id

from .core import WorldTrackerConfig


class FusionSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SWARMTRACK_FUSION_", env_nested_delimiter="__",
                                      extra="forbid")

    bus: BusSettings = Field(default_factory=BusSettings)
    instance_id: Id | None = None
    world_id: Id = Field("world", description="the id the fused tracks are published under (keys.tracks)")
    rigs: list[Id] | None = Field(None, min_length=1, description="rigs to fuse; unset: every rig that "
                                  "publishes points")
    reference_rig: Id | None = Field(None, description="the clock every other rig's offset is measured against; "
                                     "unset: the first of `rigs`, or the first rig heard")
    tracker: WorldTrackerConfig = Field(default_factory=WorldTrackerConfig)
    align_tolerance_s: float = Field(0.02, gt=0, description="capture times this close are one instant "
                                     "(under half a frame interval)")
    max_wait_s: float = Field(0.1, ge=0, description="how long an instant waits for a slower rig's points")
    rig_silent_after_s: float = Field(1.0, gt=0, description="a rig heard from no longer than this is not "
                                      "waited for (its triangulator's liveliness token ends the wait at once)")
    clock_offset_warn_s: float = Field(0.01, gt=0, description="a rig's clock this far off the reference's "
                                       "is reported (log, stats)")
    history_samples: int = Field(750, ge=1, description="TracksMsg kept for subscribers that missed them")
    inbox_size: int = Field(1024, ge=1)
    stats_interval_s: float = Field(10.0, ge=0)

    @model_validator(mode="after")
    def _world_is_not_a_rig(self) -> "FusionSettings":
        if self.rigs is not None and self.world_id in self.rigs:
            raise ValueError(f"world_id ({self.world_id}) must not be one of rigs: its tracks would feed the fusion")
        if self.rigs is not None and self.reference_rig is not None and self.reference_rig not in self.rigs:
            raise ValueError(f"reference_rig ({self.reference_rig}) must be one of rigs ({self.rigs})")
        return self

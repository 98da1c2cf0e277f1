"""Source configs: one pydantic model per kind, chosen by its ``type`` field."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal, Mapping, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator, model_validator
from swarmtrack_shared.settings import load_mapping

from .base import SourceOpenError


# ---- configs ------------------------------------------------------------------------------
class BackoffPolicy(BaseModel):
    """Reopen tries for a dropped stream: waits initial, initial*factor, ... capped at max_delay."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_attempts: int = Field(5, ge=1, le=1000)
    initial_delay_s: float = Field(0.5, gt=0)
    factor: float = Field(2.0, ge=1.0)
    max_delay_s: float = Field(8.0, gt=0)

    @model_validator(mode="after")
    def _cap_not_below_start(self) -> "BackoffPolicy":
        if self.max_delay_s < self.initial_delay_s:
            raise ValueError("max_delay_s must be >= initial_delay_s")
        return self

    def delay_s(self, failures: int) -> float:
        """Wait after the ``failures``-th consecutive failed try (counted from 0)."""
        return min(self.max_delay_s, self.initial_delay_s * self.factor**failures)

    def delays(self) -> list[float]:
        """All waits of one reconnection episode (one fewer than the tries)."""
        return [self.delay_s(k) for k in range(self.max_attempts - 1)]


class _SourceConfigBase(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    # Rig file (swarmtrack_camera.calibrate output); when set, pairs are rectified.
    calibration: Path | None = None


class _FileSourceConfig(_SourceConfigBase):
    realtime: bool = False


class VideoPairConfig(_FileSourceConfig):
    type: Literal["video_pair"] = "video_pair"
    left: Path
    right: Path
    pairing: Literal["index", "timestamp"] = "index"
    tolerance_s: float = Field(0.010, ge=0)


class SideBySideVideoConfig(_FileSourceConfig):
    type: Literal["side_by_side"] = "side_by_side"
    path: Path


class ImageFoldersConfig(_FileSourceConfig):
    type: Literal["image_folders"] = "image_folders"
    left_dir: Path
    right_dir: Path
    pairing: Literal["index", "timestamp"] = "index"
    tolerance_s: float = Field(0.010, ge=0)
    # The timestamp is the last match of this regex in the file stem, times timestamp_unit_s.
    timestamp_regex: str = r"\d+(?:\.\d+)?"
    timestamp_unit_s: float = Field(1.0, gt=0)
    # Frame rate for index pairing: sets t_capture_s = index / fps and the realtime pace.
    fps: float = Field(25.0, gt=0)

    @field_validator("timestamp_regex")
    @classmethod
    def _regex_compiles(cls, value: str) -> str:
        try:
            re.compile(value)
        except re.error as exc:
            raise ValueError(f"invalid regex: {exc}") from exc
        return value


class LiveStereoConfig(_SourceConfigBase):
    type: Literal["live"] = "live"
    left: int | str  # V4L2 index, device path, or RTSP/HTTP URL
    right: int | str
    # Frames whose grab times differ by more than this are not paired; the older one is dropped.
    tolerance_s: float = Field(0.020, gt=0)
    max_resync_grabs: int = Field(10, ge=0)
    open_timeout_s: float = Field(5.0, gt=0)
    read_timeout_s: float = Field(5.0, gt=0)
    frame_width: int | None = Field(None, gt=0)
    frame_height: int | None = Field(None, gt=0)
    fps: float | None = Field(None, gt=0)
    reconnect: BackoffPolicy = BackoffPolicy()

    @field_validator("left", "right")
    @classmethod
    def _digits_mean_device_index(cls, value: int | str) -> int | str:
        # JSON/YAML/CLI often carry the device index as a string; "0" is camera 0, not a file.
        if isinstance(value, str) and value.strip().isdigit():
            return int(value)
        if isinstance(value, int) and value < 0:
            raise ValueError("device index must be >= 0")
        return value


SourceConfig = Annotated[
    Union[VideoPairConfig, SideBySideVideoConfig, ImageFoldersConfig, LiveStereoConfig],
    Field(discriminator="type"),
]
_SOURCE_CONFIG_ADAPTER: TypeAdapter = TypeAdapter(SourceConfig)


def parse_source_config(data: Mapping[str, Any]) -> SourceConfig:
    return _SOURCE_CONFIG_ADAPTER.validate_python(data)


def load_source_config(path: str | Path) -> SourceConfig:
    """A source config from a JSON or YAML file."""
    path = Path(path)
    if not path.is_file():
        raise SourceOpenError(f"source config not found: {path}")
    data = load_mapping(path)
    return parse_source_config(data)



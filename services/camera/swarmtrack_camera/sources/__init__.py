"""Frame-pair sources for real data: video files, image folders, live cameras.

Every stereo source is a :class:`FrameSource`: an iterator of :class:`FramePair` (BGR uint8 left
and right images of the same size), with ``close()`` and context-manager support. Build one from
a config with :func:`open_source`; the config's ``type`` picks the kind:

- ``video_pair``: two video files (left, right), paired by frame index or by timestamp.
- ``side_by_side``: one video whose frames hold left and right halves side by side.
- ``image_folders``: two folders of images, each sorted by name, paired by index or by a
  timestamp parsed from the file name.
- ``live``: two cameras (V4L2 index or device path, or an RTSP/HTTP URL), paired by grab time,
  reconnecting with exponential backoff when a stream drops.

``t_capture_s`` is the media time in seconds for files (the video's timestamp, the timestamp in
the image name, or index / fps) and the wall-clock time (time.time) of the left grab for live
cameras. With ``realtime`` true, file sources are paced to their timestamps; otherwise they run as
fast as they can be read. With ``calibration`` set (a rig file from swarmtrack_camera.calibrate),
pairs come out rectified.

One module per kind: ``config`` (the configs), ``timing`` (pairing, backoff, pacing: pure logic),
``base`` (errors and the interface), ``files`` and ``live``.
"""

from __future__ import annotations

from typing import Any, Mapping

from swarmtrack_camera.calibration import CalibrationError
from swarmtrack_camera.rectify import Rectifier

from .base import FramePair, FrameSizeError, FrameSource, SourceError, SourceOpenError
from .config import (
    BackoffPolicy,
    ImageFoldersConfig,
    LiveStereoConfig,
    SideBySideVideoConfig,
    SourceConfig,
    VideoPairConfig,
    load_source_config,
    parse_source_config,
)
from .files import ImageFolderSource, SideBySideVideoSource, VideoPairSource, split_side_by_side, timestamp_from_name
from .live import LiveStereoSource, open_capture, retry_with_backoff
from .timing import TimestampPairer

__all__ = [
    "BackoffPolicy", "FramePair", "FrameSizeError", "FrameSource", "ImageFolderSource", "ImageFoldersConfig",
    "LiveStereoConfig", "LiveStereoSource", "SideBySideVideoConfig", "SideBySideVideoSource", "SourceConfig",
    "SourceError", "SourceOpenError", "TimestampPairer", "VideoPairConfig", "VideoPairSource", "load_source_config",
    "open_capture", "open_source", "parse_source_config", "retry_with_backoff", "split_side_by_side",
    "timestamp_from_name",
]


# ---- construction -------------------------------------------------------------------------
def open_source(config: SourceConfig | Mapping[str, Any]) -> FrameSource:
    """Open the source a config describes (a config model or a dict with ``type``)."""
    if isinstance(config, Mapping):
        config = parse_source_config(config)
    rectifier = None
    if config.calibration is not None:
        try:
            rectifier = Rectifier.from_file(config.calibration)
        except CalibrationError as exc:
            raise SourceOpenError(str(exc)) from exc
    if isinstance(config, VideoPairConfig):
        return VideoPairSource(config, rectifier)
    if isinstance(config, SideBySideVideoConfig):
        return SideBySideVideoSource(config, rectifier)
    if isinstance(config, ImageFoldersConfig):
        return ImageFolderSource(config, rectifier)
    if isinstance(config, LiveStereoConfig):
        return LiveStereoSource(config, rectifier)
    raise TypeError(f"unknown source config {type(config).__name__}")



"""Where the camera service's frames come from: the simulator (default) or a real frame source.

A :class:`FrameProvider` hands the frame loop stereo pairs with a frame time, says how to turn
that time into a capture time, whether the loop should pace on it, and which rig describes the
pairs; only the simulator has ground truth.
"""

from __future__ import annotations

import abc
import collections
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from swarmtrack_shared.rig import StereoRig

log = logging.getLogger("swarmtrack.camera")


@dataclass(frozen=True, slots=True)
class ProvidedFrame:
    seq: int
    t_s: float  # frame time: sim clock or media time (relative), or wall-clock time (live)
    left: np.ndarray  # (H, W, 3) uint8 BGR, rectified
    right: np.ndarray  # (H, W, 3) uint8 BGR, rectified
    truth: Any = None  # the SimFrame behind a simulated frame (ground truth); None for real data


class FrameProvider(abc.ABC):
    rig: StereoRig
    # True: t_s is a relative clock (starting near 0) that the loop paces on and anchors at the
    # start's wall time; False: t_s is already a wall-clock capture time (live cameras).
    relative_time: bool = True

    @abc.abstractmethod
    def next_frame(self) -> ProvidedFrame | None:
        """The next pair, or None when the source has ended."""

    @abc.abstractmethod
    def describe(self) -> str:
        """One line for the log: what is being played."""

    def capture_time(self, frame: ProvidedFrame, epoch_s: float) -> float:
        return epoch_s + frame.t_s if self.relative_time else frame.t_s

    # Sources that can pass over a frame without producing it (the simulator) say when their
    # next frame is and how far apart frames are; files and cameras hand over what they have.
    frame_interval_s: float | None = None

    def next_t_s(self) -> float | None:
        """The frame time of the frame :meth:`next_frame` would hand over next (None: unknown
        before producing it)."""
        return None

    def skip(self) -> tuple[int, float]:
        """Pass over the next frame without producing its images -> its (seq, t_s). Only a
        provider whose :meth:`next_t_s` is not None can."""
        raise NotImplementedError(f"{type(self).__name__} cannot skip frames")

    def close(self) -> None:
        """Release files and devices; the default has none."""


class SimulatedProvider(FrameProvider):
    """The simulated rig of a scenario; never ends."""

    def __init__(self, scenario: str | Path, rig_id: str | None = None, prerender_frames: int = 0) -> None:
        """``scenario``: a bundled scenario name or a scenario YAML path; ``rig_id``: which of its
        rigs (None: the first); ``prerender_frames``: frames rendered now and handed out later
        without the render's cost (then the simulator renders on)."""
        from .sim import (  # the simulator's imports stay out of other tools
            Simulator,
            load_scenario,
        )

        self.scenario = load_scenario(scenario).for_rig(rig_id)
        self.rig = self.scenario.build_rig()
        self.sim = Simulator(self.scenario, self.rig)
        self.frame_interval_s = 1.0 / self.scenario.fps
        self._ready = collections.deque(self.sim.step() for _ in range(prerender_frames))

    def next_frame(self) -> ProvidedFrame:
        frame = self._ready.popleft() if self._ready else self.sim.step()
        return ProvidedFrame(frame.seq, frame.t, frame.left, frame.right, truth=frame)

    def next_t_s(self) -> float:
        return self._ready[0].t if self._ready else self.sim.seq / self.scenario.fps

    def skip(self) -> tuple[int, float]:
        if self._ready:
            frame = self._ready.popleft()
            return frame.seq, frame.t
        seq, t_s = self.sim.seq, self.next_t_s()
        self.sim.skip()
        return seq, t_s

    def describe(self) -> str:
        return f"scenario {self.scenario.name}, {self.scenario.n_drones} drones, {self.scenario.fps} fps"


def source_rig(config, rig_file: Path | None) -> StereoRig:
    """The rig of a real source: the rig file if given, else the rectified rig of its calibration.

    A source without either has no geometry to triangulate with, which is a configuration error.
    """
    if rig_file is not None:
        return StereoRig.from_file(rig_file)
    if config.calibration is not None:
        from .calibration import StereoCalibration

        return StereoCalibration.load(config.calibration).rectified_rig()
    raise ValueError("a frame source needs rig_file (a StereoRig JSON, e.g. from calibrate --rig-out) "
                     "or a calibration in its config: the triangulator needs the rig's geometry")


class SourceProvider(FrameProvider):
    """Frame pairs of a real source (videos, image folders, live cameras), rectified when the
    source config names a calibration. Files end; live cameras run until stopped."""

    def __init__(self, config, rig_file: Path | None = None) -> None:
        from .sources import LiveStereoConfig, open_source

        self.config = config
        self.rig = source_rig(config, rig_file)
        self.relative_time = not isinstance(config, LiveStereoConfig)
        self.source = open_source(config)
        self._size_checked = False

    def next_frame(self) -> ProvidedFrame | None:
        pair = next(self.source, None)
        if pair is None:
            return None
        if not self._size_checked:  # a rig for another image size would triangulate garbage
            height, width = pair.left.shape[:2]
            if (width, height) != (self.rig.width, self.rig.height):
                raise ValueError(f"source frames are {width}x{height} but rig {self.rig.rig_id} is "
                                 f"{self.rig.width}x{self.rig.height}")
            self._size_checked = True
        return ProvidedFrame(pair.seq, pair.t_capture_s, pair.left, pair.right)

    def describe(self) -> str:
        rectified = "rectified" if self.config.calibration is not None else "as recorded (no calibration)"
        return f"{self.config.type} source, {self.rig.width}x{self.rig.height}, {rectified}"

    def close(self) -> None:
        self.source.close()

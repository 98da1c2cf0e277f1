"""Numerical core of the tracker service: no I/O, numpy in, numpy out."""

from .config import TrackerConfig
from .motion import ConstantVelocity, MotionModel
from .state import TrackerState, TrackTable
from .tracker import Tracker3D, TrackSnapshot, TrackStatus

__all__ = ["ConstantVelocity", "MotionModel", "Tracker3D", "TrackerConfig", "TrackerState", "TrackSnapshot",
           "TrackStatus", "TrackTable"]

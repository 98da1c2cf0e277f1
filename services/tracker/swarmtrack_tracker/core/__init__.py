"""Numerical core of the tracker service: no I/O, numpy in, numpy out."""

from .state import TrackerState
from .tracker import Tracker3D, TrackerConfig, TrackSnapshot, TrackStatus

__all__ = ["Tracker3D", "TrackerConfig", "TrackerState", "TrackSnapshot", "TrackStatus"]

"""Numerical core of the tracker service: no I/O, numpy in, numpy out."""

from .tracker import Tracker3D, TrackerConfig, TrackSnapshot, TrackStatus

__all__ = ["Tracker3D", "TrackerConfig", "TrackSnapshot", "TrackStatus"]

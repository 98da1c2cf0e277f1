"""The tracker's motion model, a seam: ``Tracker3D(config, motion_model=factory)``.

As norfair takes a filter factory, Tracker3D takes a factory ``config -> MotionModel`` and
leaves every filter step to the model, batched over the track table. The model keeps each
track's estimate in the table's ``states`` (N, 6: position, velocity) and ``state_covs``
(N, 6, 6) columns, which association, the lifecycle rules and the reports read; a model with
more per-track state (an IMM's modes) declares it in ``columns`` and keeps it there too, so the
table's select and extend carry it. ``ConstantVelocity`` is the shipped model.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Protocol

import numpy as np

from . import kalman
from .state import Column, TrackTable

if TYPE_CHECKING:
    from .config import TrackerConfig


class MotionModel(Protocol):
    # Per-track arrays of the model's own, beside states and state_covs (unsaved ones start a
    # restored track at their fill).
    columns: Mapping[str, Column]

    def initiate(self, positions: np.ndarray, covariances: np.ndarray) -> dict[str, np.ndarray]:
        """New tracks at measured positions (B, 3) with covariances (B, 3, 3): their ``states``,
        ``state_covs`` and the model's own columns, (B, ...) each."""
        ...

    def predict(self, tracks: TrackTable, dt: float, noise_scales: np.ndarray) -> None:
        """Every track to dt seconds later, in place; ``noise_scales`` (N,): each track's
        factor on the process noise's std (the tracker's adaptive process noise)."""
        ...

    def update(self, tracks: TrackTable, rows: np.ndarray, measured: np.ndarray, measured_covs: np.ndarray) -> None:
        """The tracks ``rows`` (K,) with their matched positions (K, 3), covariances (K, 3, 3), in place."""
        ...

    def shift(self, tracks: TrackTable, rows: np.ndarray, dt: float) -> None:
        """The tracks ``rows`` moved dt seconds along their motion without process noise, in
        place; dt < 0: where they were (a sensor whose points are of an earlier instant)."""
        ...

    def damp_velocities(self, tracks: TrackTable, rows: np.ndarray, decay: float) -> None:
        """Scale the velocities of the tracks ``rows`` (and their covariance) by ``decay``, in place:
        a lost track's coasting (TrackerConfig.coast_velocity_half_life_s)."""
        ...


class ConstantVelocity:
    """The batched constant-velocity Kalman filter (kalman.py) with white-acceleration noise of
    std ``config.accel_std`` and a new track's velocity prior ``config.init_velocity_std``."""

    columns: Mapping[str, Column] = {}

    def __init__(self, config: TrackerConfig) -> None:
        self.accel_std, self.init_velocity_std = config.accel_std, config.init_velocity_std

    def initiate(self, positions: np.ndarray, covariances: np.ndarray) -> dict[str, np.ndarray]:
        states, state_covs = kalman.initiate(positions, covariances, self.init_velocity_std)
        return {"states": states, "state_covs": state_covs}

    def predict(self, tracks: TrackTable, dt: float, noise_scales: np.ndarray) -> None:
        kalman.predict_constant_velocity(tracks.states, tracks.state_covs, dt,
                                         kalman.white_acceleration_noise(dt, self.accel_std), noise_scales**2)

    def update(self, tracks: TrackTable, rows: np.ndarray, measured: np.ndarray, measured_covs: np.ndarray) -> None:
        kalman.update_rows(tracks.states, tracks.state_covs, rows, measured, measured_covs)

    def shift(self, tracks: TrackTable, rows: np.ndarray, dt: float) -> None:
        kalman.shift_rows(tracks.states, tracks.state_covs, rows, dt)

    def damp_velocities(self, tracks: TrackTable, rows: np.ndarray, decay: float) -> None:
        kalman.damp_velocities(tracks.states, tracks.state_covs, rows, decay)

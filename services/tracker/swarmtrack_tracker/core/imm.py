"""An interacting multiple model (IMM) motion model: constant velocity in a calm and a manoeuvring mode.

One constant-velocity filter cannot both smooth a drone that flies straight (small process
noise: the estimate averages many points) and follow one that brakes and turns (large noise: it
trusts each new point). The IMM (Blom and Bar-Shalom 1988; Bar-Shalom, Li and Kirubarajan,
*Estimation with Applications to Tracking and Navigation*, 11.6) runs one filter per mode, each
with its own white-acceleration std (``TrackerConfig.imm_accel_stds``), and weighs them by how
well each has predicted the track's points, with a Markov chain between the modes (a mode lasts
``imm_mode_dwell_s`` on average). A lost track has no points to weigh: its modes drift to even
odds, so its predicted covariance grows as the manoeuvring mode's does, which is what a drone
that may turn while hidden needs.

The tracker reads the modes' combined estimate (``states``, ``state_covs``: the moment-matched
mixture), as with any motion model; the modes live in this model's own columns of the track
table. They are not saved: a restored track starts both modes from its combined estimate, at
even odds. Every step runs compiled over the tracks (kalman.py: the interaction, the modes'
odds and the mixture are loops of their own; the prediction and the update are the
constant-velocity filter's, run on the modes as on N x M tracks).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from . import kalman
from .state import Column, TrackTable

if TYPE_CHECKING:
    from .config import TrackerConfig

MODES = 2


class InteractingMultipleModel:
    """Two constant-velocity modes (white acceleration of std ``config.imm_accel_stds``, each
    times the tracker's per-track noise factor), mixed as an IMM; a new track starts in even odds."""

    columns: Mapping[str, Column] = {
        "mode_probs": Column((MODES,), fill=0.0, saved=False),  # all zero: modes not yet set
        "mode_states": Column((MODES, kalman.STATE_DIM), saved=False),
        "mode_covs": Column((MODES, kalman.STATE_DIM, kalman.STATE_DIM), saved=False),
    }

    def __init__(self, config: TrackerConfig) -> None:
        self.accel_stds = np.asarray(config.imm_accel_stds, dtype=float)  # (MODES,): the config's type says so
        self.dwell_s = config.imm_mode_dwell_s
        self.init_velocity_std = config.init_velocity_std

    def initiate(self, positions: np.ndarray, covariances: np.ndarray) -> dict[str, np.ndarray]:
        states, state_covs = kalman.initiate(positions, covariances, self.init_velocity_std)
        return {"states": states, "state_covs": state_covs, **_modes_from(states, state_covs)}

    def transition(self, dt: float) -> np.ndarray:
        """(M, M) Markov matrix, [i, j] = P(mode j after dt | mode i): each mode is left at the
        rate 1 / dwell_s, towards the other."""
        switch = (1.0 - math.exp(-dt / self.dwell_s)) / (MODES - 1) if dt > 0 else 0.0
        matrix = np.full((MODES, MODES), switch)
        np.fill_diagonal(matrix, 1.0 - switch * (MODES - 1))
        return matrix

    def predict(self, tracks: TrackTable, dt: float, noise_scales: np.ndarray) -> None:
        if not len(tracks):
            return
        self._set_unset_modes(tracks)
        # Interaction: each mode's filter starts from the modes' estimates, weighted by the odds
        # that the track was in that mode and moves to this one; the odds become the predicted ones.
        kalman.imm_mix(tracks.mode_probs, tracks.mode_states, tracks.mode_covs, self.transition(dt))
        factors = (np.asarray(noise_scales, dtype=float)[:, None] * (self.accel_stds / self.accel_stds[0])[None]) ** 2
        kalman.predict_constant_velocity(_flat_states(tracks), _flat_covs(tracks), dt,
                                         kalman.white_acceleration_noise(dt, self.accel_stds[0]), factors.reshape(-1))
        _combine(tracks, np.arange(len(tracks)))

    def update(self, tracks: TrackTable, rows: np.ndarray, measured: np.ndarray, measured_covs: np.ndarray) -> None:
        if not rows.size:
            return  # (the modes are set: a prediction comes first in every frame)
        # Each mode's likelihood of its point, from its own innovation, weighs the odds (no floor
        # is needed on a mode's odds: the next interaction gives it back at least its switching
        # probability); then each mode's filter takes the point.
        kalman.imm_posterior(rows, measured, measured_covs, tracks.mode_probs, tracks.mode_states, tracks.mode_covs)
        kalman.update_rows(_flat_states(tracks), _flat_covs(tracks), _mode_rows(rows),
                           np.repeat(measured, MODES, axis=0), np.repeat(measured_covs, MODES, axis=0))
        _combine(tracks, rows)

    def shift(self, tracks: TrackTable, rows: np.ndarray, dt: float) -> None:
        self._on_each_mode(tracks, rows, kalman.shift_rows, dt)

    def damp_velocities(self, tracks: TrackTable, rows: np.ndarray, decay: float) -> None:
        self._on_each_mode(tracks, rows, kalman.damp_velocities, decay)

    def _on_each_mode(self, tracks: TrackTable, rows: np.ndarray, step, value: float) -> None:
        """A kalman.py step ``step(states, state_covs, rows, value)`` on both modes of the tracks
        ``rows``, in place, then their mixture again."""
        if not rows.size:
            return
        self._set_unset_modes(tracks)
        step(_flat_states(tracks), _flat_covs(tracks), _mode_rows(rows), value)
        _combine(tracks, rows)

    def _set_unset_modes(self, tracks: TrackTable) -> None:
        """Tracks whose modes are unset (restored from a saved state, or added by a caller that
        set only states and covariances) start both modes from their estimate."""
        unset = np.flatnonzero(tracks.mode_probs.sum(axis=1) == 0.0)
        if unset.size:
            modes = _modes_from(tracks.states[unset], tracks.state_covs[unset])
            for name, values in modes.items():
                getattr(tracks, name)[unset] = values


def _modes_from(states: np.ndarray, state_covs: np.ndarray) -> dict[str, np.ndarray]:
    """Both modes at the estimate (B, 6), (B, 6, 6), at even odds."""
    count = states.shape[0]
    return {"mode_probs": np.full((count, MODES), 1.0 / MODES),
            "mode_states": np.repeat(states[:, None], MODES, axis=1),
            "mode_covs": np.repeat(state_covs[:, None], MODES, axis=1)}


def _combine(tracks: TrackTable, rows: np.ndarray) -> None:
    """The tracks ``rows``' ``states`` and ``state_covs``: the mixture of their modes."""
    kalman.imm_combine(rows, tracks.mode_probs, tracks.mode_states, tracks.mode_covs, tracks.states, tracks.state_covs)


def _mode_rows(rows: np.ndarray) -> np.ndarray:
    """Rows (K,) of the track table -> the (K * M,) rows of their modes in the flat views."""
    return (np.asarray(rows)[:, None] * MODES + np.arange(MODES)[None]).reshape(-1)


def _flat_states(tracks: TrackTable) -> np.ndarray:
    """The modes' states as (N * M, 6), a view: kalman.py's steps run on the modes as on tracks."""
    return _flat_view(tracks.mode_states, (-1, kalman.STATE_DIM))


def _flat_covs(tracks: TrackTable) -> np.ndarray:
    return _flat_view(tracks.mode_covs, (-1, kalman.STATE_DIM, kalman.STATE_DIM))


def _flat_view(array: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    # A reshape of a non-contiguous array is a copy, and the steps' in-place results would be lost.
    if not array.flags.c_contiguous:
        raise ValueError("the IMM's mode columns must be C-contiguous (the track table makes them so)")
    return array.reshape(shape)

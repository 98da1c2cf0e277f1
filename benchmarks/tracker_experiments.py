"""Tracker designs tried against the shipped Tracker3D and not adopted, kept so the comparison
can be re-run (benchmarks/identity_study.py score --variant 'NAME={"experiment": ...}').

- ``IMMTracker3D``: an interacting multiple model filter (Blom and Bar-Shalom) of
  constant-velocity modes that differ in their white-acceleration std, the usual stand-in for a
  manoeuvre model (issue 12: "an IMM ..., compare it with today's filter on the fast and
  crisscross cases"). The shipped tracker's stand-in is one filter whose process noise follows
  its normalised innovations (TrackerConfig.adaptive_accel_max_scale).
- ``JointAssociationTracker3D``: ByteTrack's first two stages solved as one assignment, so a
  confirmed track can take its drone's weak box while a lost neighbour takes the strong one.

Both change only the filter or the association; gating, births, coasting bounds and the
report policy are Tracker3D's own.
"""

from __future__ import annotations

import numpy as np
from swarmtrack_tracker.core import Tracker3D, TrackerConfig, TrackStatus, kalman
from swarmtrack_tracker.core.association import _pair_costs, _solve_pairs, associate, candidate_pairs


class IMMTracker3D(Tracker3D):
    """Tracker3D with an IMM of len(accel_stds) constant-velocity modes. The base arrays
    (_states, _state_covs) hold the modes' moment-matched combination, which association,
    lifecycle and reports read. With one mode it is Tracker3D exactly."""

    def __init__(self, config: TrackerConfig | None = None, accel_stds=(1.5, 9.0), p_stay: float = 0.95):
        self.accel_stds = np.asarray(accel_stds, dtype=float)  # (J,) m/s^2 per mode
        modes = self.accel_stds.size
        switch = (1.0 - p_stay) / (modes - 1) if modes > 1 else 0.0
        # Markov chain of the modes: stay with p_stay, else any other mode alike.
        self.transitions = np.full((modes, modes), switch) + np.eye(modes) * (1.0 - switch * modes)  # (J, J)
        super().__init__(config)

    def _drop_all_tracks(self) -> None:
        super()._drop_all_tracks()
        modes = self.accel_stds.size
        self._mode_states = np.empty((0, modes, kalman.STATE_DIM))  # (N, J, 6)
        self._mode_covs = np.empty((0, modes, kalman.STATE_DIM, kalman.STATE_DIM))  # (N, J, 6, 6)
        self._mode_probs = np.empty((0, modes))  # (N, J)

    def _combine(self, rows) -> None:
        probs, states, covs = self._mode_probs[rows], self._mode_states[rows], self._mode_covs[rows]
        combined = np.einsum("nj,nji->ni", probs, states)  # (n, 6)
        spread = states - combined[:, None]  # (n, J, 6)
        self._states[rows] = combined
        self._state_covs[rows] = np.einsum("nj,njab->nab", probs,
                                           covs + spread[..., :, None] * spread[..., None, :])

    def _predict(self, dt: float) -> None:
        self._damp_lost_velocities(dt)
        probs, states, covs = self._mode_probs, self._mode_states, self._mode_covs
        predicted_probs = probs @ self.transitions  # (N, J)
        mixing = probs[:, :, None] * self.transitions[None] / np.maximum(predicted_probs[:, None, :], 1e-300)  # (N, i, j)
        mixed = np.einsum("nij,nia->nja", mixing, states)  # (N, J, 6)
        spread = states[:, :, None, :] - mixed[:, None, :, :]  # (N, i, j, 6)
        mixed_covs = (np.einsum("nij,niab->njab", mixing, covs)
                      + np.einsum("nij,nija,nijb->njab", mixing, spread, spread))  # (N, J, 6, 6)
        transition = kalman.constant_velocity_transition(dt)
        scales = (self._process_noise_scales() ** 2)[:, None, None]  # (N, 1, 1)
        for mode, accel_std in enumerate(self.accel_stds):
            noise = kalman.white_acceleration_noise(dt, accel_std)[None] * scales
            states[:, mode], covs[:, mode] = kalman.predict(mixed[:, mode], mixed_covs[:, mode], transition, noise)
        self._mode_probs = predicted_probs
        self._combine(slice(None))

    def _correct(self, rows, measured, measured_covs) -> None:
        residuals = measured - self._states[rows, :3]
        innovation_covs = self._state_covs[rows, :3, :3] + measured_covs
        self._calibrate_coasting(rows, residuals, innovation_covs)
        self._adapt_process_noise(rows, residuals, innovation_covs)
        log_likelihood = np.empty((rows.size, self.accel_stds.size))  # (K, J), up to a constant
        for mode in range(self.accel_stds.size):
            states, covs = self._mode_states[rows, mode], self._mode_covs[rows, mode]
            distances_sq, log_dets = kalman.mahalanobis_sq(measured - states[:, :3], covs[:, :3, :3] + measured_covs)
            log_likelihood[:, mode] = -0.5 * (distances_sq + log_dets)
            self._mode_states[rows, mode], self._mode_covs[rows, mode] = kalman.update(
                states, covs, measured, measured_covs)
        log_posterior = log_likelihood + np.log(np.maximum(self._mode_probs[rows], 1e-300))
        posterior = np.exp(log_posterior - log_posterior.max(axis=1, keepdims=True))
        self._mode_probs[rows] = posterior / posterior.sum(axis=1, keepdims=True)
        self._combine(rows)

    def _damp_lost_velocities(self, dt: float) -> None:
        # The modes' velocities; _predict combines them into _states afterwards.
        damping = self._lost_velocity_decay(dt)
        if damping is None:
            return
        lost, decay = damping
        self._mode_states[lost, :, 3:] *= decay
        self._mode_covs[lost, :, 3:, :] *= decay
        self._mode_covs[lost, :, :, 3:] *= decay

    def _keep_live_tracks(self, matched):
        keep = super()._keep_live_tracks(matched)
        self._mode_states, self._mode_covs = self._mode_states[keep], self._mode_covs[keep]
        self._mode_probs = self._mode_probs[keep]
        return keep

    def _start_tracks(self, positions, covariances, t) -> None:
        super()._start_tracks(positions, covariances, t)
        modes = self.accel_stds.size
        states, covs = kalman.initiate(positions, covariances, self.config.init_velocity_std)
        self._mode_states = np.concatenate([self._mode_states, np.repeat(states[:, None], modes, axis=1)])
        self._mode_covs = np.concatenate([self._mode_covs, np.repeat(covs[:, None], modes, axis=1)])
        self._mode_probs = np.concatenate([self._mode_probs, np.full((positions.shape[0], modes), 1.0 / modes)])

    def restore_state(self, state) -> None:
        raise NotImplementedError("an experiment: its mode states are not part of TrackerState")


class JointAssociationTracker3D(Tracker3D):
    """Stages 2 and 3 of Tracker3D's association (high-score detections to confirmed and lost
    tracks, then low-score ones to the confirmed tracks left) solved as one assignment, with the
    same gate and cost: a low-score detection is admissible for confirmed tracks only. The most
    pairs first, as in every stage; then tentative tracks take the high-score detections left."""

    def _associate(self, positions, covariances, scores) -> np.ndarray:
        cfg = self.config
        track_positions, track_covs = self._states[:, :3], self._state_covs[:, :3, :3]  # (N, 3), (N, 3, 3)
        det_of_track = np.full(self._ids.shape[0], -1, dtype=np.intp)  # (N,)
        gate_covs = covariances * cfg.gate_cov_scale  # (M, 3, 3)
        high = np.flatnonzero(scores >= cfg.high_score)
        low = np.flatnonzero((scores >= cfg.low_score) & (scores < cfg.high_score))
        tracks = np.flatnonzero(self._status != TrackStatus.TENTATIVE)
        dets = np.concatenate([high, low])
        track_idx, det_idx = candidate_pairs(track_positions[tracks], track_covs[tracks], positions[dets],
                                             gate_covs[dets], cfg.gate, cfg.gate_options.min_gate_m)
        if track_idx.size:
            costs, inside = _pair_costs(track_positions[tracks], track_covs[tracks], positions[dets],
                                        gate_covs[dets], track_idx, det_idx, cfg.gate, cfg.gate_options)
            allowed = inside & ((det_idx < high.size) | (self._status[tracks[track_idx]] == TrackStatus.CONFIRMED))
            if allowed.any():
                rows, cols = _solve_pairs(track_idx[allowed], det_idx[allowed], costs[allowed],
                                          cfg.gate_options.max_cardinality)
                det_of_track[tracks[rows]] = dets[cols]
        used = np.zeros(scores.shape[0], dtype=bool)
        used[det_of_track[det_of_track >= 0]] = True
        left, tentative = high[~used[high]], np.flatnonzero(self._status == TrackStatus.TENTATIVE)
        hit_tracks, hit_dets = associate(track_positions[tentative], track_covs[tentative], positions[left],
                                         gate_covs[left], cfg.gate, cfg.gate_options)
        det_of_track[tentative[hit_tracks]] = left[hit_dets]
        return det_of_track


EXPERIMENTS = {"imm": IMMTracker3D, "joint_association": JointAssociationTracker3D}


def make_core(config: TrackerConfig, experiment: dict | None) -> Tracker3D:
    """Tracker3D(config), or the experiment ``{"kind": name, **its keyword arguments}``."""
    if not experiment:
        return Tracker3D(config)
    options = dict(experiment)
    kind = options.pop("kind")
    if kind not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {kind!r}; known: {sorted(EXPERIMENTS)}")
    return EXPERIMENTS[kind](config, **options)

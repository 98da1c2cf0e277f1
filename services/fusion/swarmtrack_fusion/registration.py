"""Registration of a stereo rig: its pose in the world from the tracks it shares with a reference rig.

A rig without a surveyed pose publishes positions in its own frame (the pose its rig file holds,
perhaps the identity). Given both rigs' track histories over the same few seconds, ``register``
finds the rigid transform with p_reference = R @ p_other + t, not knowing which track of one rig
is which of the other (track ids are per rig):

1. both rigs' tracks are resampled onto common times, linearly between samples at most
   ``max_gap_s`` apart; a track covering less than ``min_duration_s`` of them is ignored;
2. candidate track pairs from a rigid-invariant feature, each track's speed profile |v(t)|: the
   assignment of least profile distance (``linear_sum_assignment``) plus each reference track's
   next best candidates;
3. RANSAC over those candidates: each hypothesis is two candidate pairs whose mutual distance
   profiles agree (the distance between two simultaneous drones is invariant too), fitted by
   least squares (Kabsch: no scale, det +1), and scored by how many of the other rig's tracks it
   brings within ``gate_m`` of a reference track;
4. refinement: under the best fit each other-rig track is paired with its nearest reference track
   (mean distance over their common times, gated), the transform refitted on all their
   simultaneous points until the pairs settle; then trimmed least squares drops the point pairs
   whose residual exceeds ``trim_factor`` times the median (a glitch, a stretch on a wrong drone).

5. the clocks: a rig whose stamps run late by dt shows where a drone was dt earlier, so under the
   fit its points lie about -v dt from the reference's (v the drone's velocity). The least-squares
   dt over the kept pairs is taken off the other rig's times and steps 1-4 run again, until dt
   settles (``clock_tolerance_s``); ``Registration.clock_offset_s`` is the total, positive when
   the other rig's stamps are late (the fusion's convention: it then fuses that rig on the
   reference's clock). Without it an offset leaves a residual of about speed * dt and bends the fit.

Pure numerics: no I/O (``register_cli`` reads the tracks and writes the rig file).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import linear_sum_assignment
from swarmtrack_shared.rig import StereoRig


@dataclass(frozen=True)
class TrackSeries:
    """One track's samples in its rig's frame: ``times_s`` (n,) strictly increasing, ``positions_m`` (n, 3)."""

    times_s: np.ndarray
    positions_m: np.ndarray

    def __post_init__(self) -> None:
        times = np.asarray(self.times_s, dtype=float)
        positions = np.asarray(self.positions_m, dtype=float)
        if times.ndim != 1 or positions.shape != (len(times), 3):
            raise ValueError(f"times (n,) and positions (n, 3) expected, got {times.shape} and {positions.shape}")
        if not (np.isfinite(times).all() and np.isfinite(positions).all()):
            raise ValueError("times and positions must be finite")
        if np.any(np.diff(times) <= 0):
            raise ValueError("times must be strictly increasing")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "positions_m", positions)


RigTracks = Mapping[int, TrackSeries]  # track id (per rig) -> its samples
SCORE_TIMES = 25  # common times a hypothesis is scored on: enough to tell drones apart over seconds


def tracks_from_samples(samples: Iterable[tuple[int, float, tuple[float, float, float]]]) -> dict[int, TrackSeries]:
    """(track id, time, position) samples in any order -> one TrackSeries per id; of two samples of
    a track at the same time the later one given is kept."""
    by_id: dict[int, dict[float, tuple[float, float, float]]] = {}
    for track_id, t, position in samples:
        by_id.setdefault(int(track_id), {})[float(t)] = position
    return {track_id: TrackSeries(np.array(sorted(states)), np.array([states[t] for t in sorted(states)]))
            for track_id, states in by_id.items()}


@dataclass(frozen=True)
class RegistrationSettings:
    step_s: float | None = None  # common time step; None: the reference's median sample interval
    max_gap_s: float = 0.2  # longest gap between two samples of a track bridged by interpolation
    min_duration_s: float = 1.0  # a track must cover this much common time to count
    speed_lag_s: float = 0.2  # speeds from positions this far apart (one frame's difference is all noise)
    gate_m: float = 0.3  # a track is its nearest reference track's only within this mean distance
    min_tracks: int = 3  # fewest reference tracks the fit must rest on
    min_spread_m: float = 0.05  # RMS distance of the points off their best line, below which the fit is degenerate
    candidates_per_track: int = 3  # other-rig tracks proposed for each reference track
    max_hypotheses: int = 500
    trim_factor: float = 3.0  # point pairs (and track pairs) beyond this times the median residual (distance) are dropped
    estimate_clock_offset: bool = True  # step 5 of the module's text; False: the clocks are taken as shared
    max_clock_offset_s: float = 1.0  # an estimate beyond this is an error (the rigs' tracks hardly overlap in time)
    clock_tolerance_s: float = 0.001  # step 5 stops once an iteration moves dt by less than this
    # sum of |v|^2 over the kept point pairs, (m/s)^2, below which the drones moved too little to
    # tell a clock offset (10: a thousand pairs at 0.1 m/s; 1 cm of noise then gives dt to ~3 ms)
    min_clock_motion: float = 10.0

    def __post_init__(self) -> None:
        positive = ("max_gap_s", "min_duration_s", "speed_lag_s", "gate_m", "min_spread_m", "trim_factor",
                    "max_clock_offset_s", "clock_tolerance_s", "min_clock_motion")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, not {getattr(self, name)}")
        if self.step_s is not None and not self.step_s > 0:
            raise ValueError(f"step_s must be > 0 (or None), not {self.step_s}")
        for name in ("min_tracks", "candidates_per_track", "max_hypotheses"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, not {getattr(self, name)}")


@dataclass(frozen=True)
class Registration:
    """The transform reference_from_other, p_reference = rotation @ p_other + translation, and its fit."""

    rotation: np.ndarray  # (3, 3), proper
    translation: np.ndarray  # (3,)
    rms_residual_m: float  # over the point pairs kept
    point_pairs: int  # simultaneous (reference, other) positions the fit used
    track_pairs: tuple[tuple[int, int], ...]  # (reference id, other id) pairs those came from
    # s, positive: the other rig's stamps are late (it says t for what happened at t - dt); its
    # times were taken as t - dt for the fit. None: not estimated (settings) or the drones moved
    # too little to tell.
    clock_offset_s: float | None = None

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points in the other rig's frame -> (N, 3) in the reference's."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    @property
    def rotation_deg(self) -> float:
        """The rotation's angle."""
        return math.degrees(math.acos(float(np.clip((np.trace(self.rotation) - 1.0) / 2.0, -1.0, 1.0))))


def fit_rigid(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform (Kabsch, no scale) of (N, 3) ``source`` onto (N, 3) ``target``:
    (R (3, 3) with det +1, t (3,)) minimising sum |R @ s + t - target|^2."""
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    covariance = (source - source_mean).T @ (target - target_mean)  # (3, 3)
    u, _, vt = np.linalg.svd(covariance)
    # det -1 would be a mirror image, not a pose: flip the least determined axis instead.
    reflection = -1.0 if np.linalg.det(vt.T @ u.T) < 0 else 1.0
    rotation = vt.T @ np.diag([1.0, 1.0, reflection]) @ u.T
    return rotation, target_mean - rotation @ source_mean


def line_spread_m(points: np.ndarray) -> float:
    """RMS distance of (N, 3) points from their best-fitting line: near 0, a rotation about that
    line is not determined."""
    centred = points - points.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False) / math.sqrt(len(points))
    return float(math.hypot(singular[1], singular[2]))


def registered_rig(rig: StereoRig, registration: Registration) -> StereoRig:
    """``rig`` with its pose composed with the fit: the positions it published, R_cur @ p_cam + t_cur,
    mapped by (R, t), so its new pose is (R @ R_cur, R @ t_cur + t)."""
    rotation = registration.rotation @ rig.R_world_from_left
    position = registration.rotation @ rig.t_world_from_left + registration.translation
    return StereoRig.model_validate({**rig.model_dump(),
                                     "rotation_world_from_left": tuple(tuple(float(v) for v in row) for row in rotation),
                                     "position_world_m": tuple(float(v) for v in position)})


# ---- resampling --------------------------------------------------------------------------------
def common_times(reference: RigTracks, other: RigTracks, settings: RegistrationSettings) -> np.ndarray:
    """The times (G,) both rigs' tracks span, a step apart."""
    for name, tracks in (("reference", reference), ("other", other)):
        if not tracks:
            raise ValueError(f"the {name} rig has no tracks")
    spans = [(min(s.times_s[0] for s in tracks.values()), max(s.times_s[-1] for s in tracks.values()))
             for tracks in (reference, other)]
    start, end = max(spans[0][0], spans[1][0]), min(spans[0][1], spans[1][1])
    if end - start < settings.min_duration_s:
        raise ValueError(f"the rigs' tracks share {max(end - start, 0.0):.2f} s (reference {spans[0][0]:.2f}.."
                         f"{spans[0][1]:.2f} s, other {spans[1][0]:.2f}..{spans[1][1]:.2f} s): need at least "
                         f"min_duration_s={settings.min_duration_s} s of common time (do they share a clock?)")
    step = settings.step_s
    if step is None:
        intervals = np.concatenate([np.diff(s.times_s) for s in reference.values()])
        step = float(np.median(intervals)) if len(intervals) else settings.max_gap_s / 2
    return np.arange(start, end + step / 2, step)


def resample(tracks: RigTracks, times: np.ndarray, max_gap_s: float) -> tuple[list[int], np.ndarray]:
    """Track ids and positions (N, G, 3) at ``times`` (G,), interpolated linearly between two
    samples at most ``max_gap_s`` apart; NaN where a track has none such."""
    ids = sorted(tracks)
    out = np.full((len(ids), len(times), 3), np.nan)
    for row, track_id in enumerate(ids):
        t, p = tracks[track_id].times_s, tracks[track_id].positions_m
        if len(t) < 2:
            continue
        right = np.clip(np.searchsorted(t, times), 1, len(t) - 1)  # (G,) first sample at or after each time
        t0, t1 = t[right - 1], t[right]
        inside = (times >= t0) & (times <= t1) & (t1 - t0 <= max_gap_s)
        weight = ((times - t0) / (t1 - t0))[:, None]
        out[row, inside] = (p[right - 1] * (1.0 - weight) + p[right] * weight)[inside]
    return ids, out


def _seen_enough(ids: list[int], positions: np.ndarray, min_samples: int) -> tuple[list[int], np.ndarray]:
    """Only the tracks with at least ``min_samples`` resampled positions."""
    keep = np.isfinite(positions[..., 0]).sum(axis=1) >= min_samples
    return [i for i, k in zip(ids, keep) if k], positions[keep]


# ---- features and association ----------------------------------------------------------------------
def _speeds(positions: np.ndarray, lag: int, step_s: float) -> np.ndarray:
    """(N, G, 3) positions -> (N, G) speeds from central differences over 2 * lag steps; NaN at the ends."""
    speeds = np.full(positions.shape[:2], np.nan)
    if 2 * lag >= positions.shape[1]:
        return speeds
    speeds[:, lag:-lag] = np.linalg.norm(positions[:, 2 * lag:] - positions[:, :-2 * lag], axis=2) / (2 * lag * step_s)
    return speeds


def _mean_over_common(values: np.ndarray, min_samples: int) -> np.ndarray:
    """(A, B, G) values, NaN where undefined -> (A, B) means over the G where defined; inf where
    fewer than ``min_samples`` are."""
    defined = np.isfinite(values)
    count = defined.sum(axis=2)
    total = np.where(defined, values, 0.0).sum(axis=2)
    return np.where(count >= min_samples, total / np.maximum(count, 1), np.inf)


def _track_distances(reference: np.ndarray, other: np.ndarray, min_samples: int) -> np.ndarray:
    """(A, G, 3), (B, G, 3) in one frame -> (A, B) mean distance of simultaneous positions."""
    return _mean_over_common(np.linalg.norm(reference[:, None] - other[None], axis=3), min_samples)


def _nearest_pairs(distances: np.ndarray, gate_m: float) -> list[tuple[int, int]]:
    """(reference row, other row) of each other-rig track's nearest reference track within the gate
    (a reference track may take several: fragments of one drone the other rig's tracker split)."""
    nearest = np.argmin(distances, axis=0)  # (B,)
    return [(int(a), b) for b, a in enumerate(nearest) if distances[a, b] <= gate_m]


def _candidates(speed_cost: np.ndarray, per_track: int) -> list[tuple[int, int]]:
    """Candidate (reference row, other row) pairs, best speed match first: the optimal assignment's
    and each reference track's ``per_track`` best."""
    finite = np.isfinite(speed_cost)
    rows, cols = linear_sum_assignment(np.where(finite, speed_cost, 1e9))
    pairs = {(int(a), int(b)) for a, b in zip(rows, cols) if finite[a, b]}
    for a in range(speed_cost.shape[0]):
        pairs.update((a, int(b)) for b in np.argsort(speed_cost[a])[:per_track] if finite[a, b])
    return sorted(pairs, key=lambda pair: speed_cost[pair])


# ---- fitting -------------------------------------------------------------------------------------------
def _point_pairs(reference: np.ndarray, other: np.ndarray, pairs: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Stacked simultaneous positions (M, 3) of the other rig and (M, 3) of the reference, of ``pairs``."""
    both = [np.isfinite(reference[a, :, 0]) & np.isfinite(other[b, :, 0]) for a, b in pairs]
    return (np.concatenate([other[b][m] for (_, b), m in zip(pairs, both)]),
            np.concatenate([reference[a][m] for (a, _), m in zip(pairs, both)]))


def _transformed(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    return points @ rotation.T + translation


class _Problem:
    """Both rigs' resampled tracks and the settings: what every step of ``register`` works on."""

    def __init__(self, reference: RigTracks, other: RigTracks, settings: RegistrationSettings) -> None:
        self.settings = settings
        times = common_times(reference, other, settings)
        self.step_s = float(times[1] - times[0]) if len(times) > 1 else settings.max_gap_s
        self.min_samples = max(2, math.ceil(settings.min_duration_s / self.step_s))
        seen = []
        for name, tracks in (("reference", reference), ("other", other)):
            ids, positions = _seen_enough(*resample(tracks, times, settings.max_gap_s), self.min_samples)
            if len(ids) < settings.min_tracks:
                raise ValueError(f"the {name} rig has {len(ids)} track(s) covering min_duration_s="
                                 f"{settings.min_duration_s} s of the common time: need min_tracks={settings.min_tracks}")
            seen.append((ids, positions))
        (self.reference_ids, self.reference), (self.other_ids, self.other) = seen

    def hypotheses(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Transforms fitted on two candidate pairs each whose mutual distances agree; ValueError
        when every pair of candidates is degenerate or none agree."""
        lag = max(1, round(self.settings.speed_lag_s / self.step_s))
        speed_cost = _mean_over_common(np.abs(_speeds(self.reference, lag, self.step_s)[:, None]
                                              - _speeds(self.other, lag, self.step_s)[None]), self.min_samples)
        candidates = _candidates(speed_cost, self.settings.candidates_per_track)
        found, degenerate = [], 0
        for (a1, b1), (a2, b2) in itertools.combinations(candidates, 2):
            if a1 == a2 or b1 == b2 or not self._mutual_distances_agree(a1, b1, a2, b2):
                continue
            source, target = _point_pairs(self.reference, self.other, [(a1, b1), (a2, b2)])
            if len(source) < 3 or line_spread_m(target) < self.settings.min_spread_m:
                degenerate += 1
                continue
            found.append(fit_rigid(source, target))
            if len(found) == self.settings.max_hypotheses:
                break
        if not found:
            if degenerate:
                raise self.degenerate_error("every pair of candidate tracks")
            raise ValueError(f"no two of the {len(candidates)} candidate track pairs (speed profiles alike) keep "
                             f"their mutual distance within gate_m={self.settings.gate_m} m: the rigs may not see "
                             "the same drones at the same times")
        return found

    def _mutual_distances_agree(self, a1: int, b1: int, a2: int, b2: int) -> bool:
        reference = np.linalg.norm(self.reference[a1] - self.reference[a2], axis=1)  # (G,)
        other = np.linalg.norm(self.other[b1] - self.other[b2], axis=1)
        return bool(_mean_over_common(np.abs(reference - other)[None, None], self.min_samples)[0, 0] <= self.settings.gate_m)

    def associate(self, rotation: np.ndarray, translation: np.ndarray) -> list[tuple[int, int]]:
        """(reference row, other row) pairs under a transform: nearest within the gate, and within
        ``trim_factor`` times the pairs' median distance (another drone flying near one the other
        rig does not see stays within a loose gate; its pair would be a wrong one)."""
        distances = _track_distances(self.reference, _transformed(self.other, rotation, translation), self.min_samples)
        pairs = _nearest_pairs(distances, self.settings.gate_m)
        if not pairs:
            return pairs
        limit = self.settings.trim_factor * float(np.median([distances[pair] for pair in pairs]))
        return [pair for pair in pairs if distances[pair] <= max(limit, 1e-9)]

    def score(self, rotation: np.ndarray, translation: np.ndarray) -> tuple[int, float]:
        """How many other-rig tracks a transform brings within the gate, then (tie) their closeness;
        on every few common times only (SCORE_TIMES of them), as hundreds of hypotheses are scored."""
        stride = max(1, self.reference.shape[1] // SCORE_TIMES)
        distances = _track_distances(self.reference[:, ::stride],
                                     _transformed(self.other[:, ::stride], rotation, translation),
                                     max(2, self.min_samples // stride))
        pairs = _nearest_pairs(distances, self.settings.gate_m)
        return len(pairs), -float(sum(distances[pair] for pair in pairs))

    def degenerate_error(self, what: str) -> ValueError:
        return ValueError(f"degenerate fit: the points of {what} lie within min_spread_m={self.settings.min_spread_m} m "
                          "of one line, so the rotation about it is not determined: fly the drones apart or on "
                          "curved paths")


def _trimmed_fit(source: np.ndarray, target: np.ndarray, trim_factor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least squares refitted on the point pairs within ``trim_factor`` times the median residual
    until that set settles: (rotation, translation, mask of the pairs kept (M,))."""
    keep = np.ones(len(source), dtype=bool)
    for _ in range(10):
        rotation, translation = fit_rigid(source[keep], target[keep])
        residuals = np.linalg.norm(_transformed(source, rotation, translation) - target, axis=1)
        # The floor keeps noise-free data (residuals at rounding level) from being trimmed at random.
        new_keep = residuals <= max(trim_factor * float(np.median(residuals[keep])), 1e-9)
        if np.array_equal(new_keep, keep) or new_keep.sum() < 3:
            break
        keep = new_keep
    return rotation, translation, keep


def register(reference: RigTracks, other: RigTracks, settings: RegistrationSettings | None = None) -> Registration:
    """The transform mapping ``other``'s positions onto ``reference``'s, and the other rig's clock
    offset (see the module's text).

    ValueError, saying what is missing, when the rigs share too little time or too few tracks, when
    the common points do not determine a rotation (all on one line), or when the clock offset comes
    out beyond ``max_clock_offset_s``.
    """
    settings = settings or RegistrationSettings()
    registration, problem, pairs = _register_on_shared_clock(reference, other, settings)
    if not settings.estimate_clock_offset:
        return registration
    offset = 0.0
    for _ in range(10):
        step = _clock_offset(problem, pairs, registration, settings)
        if step is None:
            return registration
        offset += step
        if abs(offset) > settings.max_clock_offset_s:
            raise ValueError(f"the other rig's clock comes out {offset:+.3f} s off the reference's, beyond "
                             f"max_clock_offset_s={settings.max_clock_offset_s} s: are these the same drones at "
                             "the same times?")
        shifted = {track_id: TrackSeries(series.times_s - offset, series.positions_m)
                   for track_id, series in other.items()}
        registration, problem, pairs = _register_on_shared_clock(reference, shifted, settings)
        if abs(step) < settings.clock_tolerance_s:
            break
    return replace(registration, clock_offset_s=offset)


def _clock_offset(problem: _Problem, pairs: list[tuple[int, int]], registration: Registration,
                  settings: RegistrationSettings) -> float | None:
    """The least-squares dt of r = -v dt over the pairs' simultaneous points (r: the other rig's
    point under the fit minus the reference's, v: the reference track's velocity, from positions
    ``speed_lag_s`` apart); None when the drones moved too little (``min_clock_motion``)."""
    lag = max(1, round(settings.speed_lag_s / problem.step_s))
    if 2 * lag >= problem.reference.shape[1]:
        return None
    vv = vr = 0.0
    for a, b in pairs:
        reference = problem.reference[a]
        velocity = (reference[2 * lag:] - reference[:-2 * lag]) / (2 * lag * problem.step_s)  # (G - 2 lag, 3)
        residual = (_transformed(problem.other[b], registration.rotation, registration.translation)
                    - reference)[lag:-lag]
        both = np.isfinite(velocity[:, 0]) & np.isfinite(residual[:, 0])
        # Only residuals the fit kept: a glitch or a stretch on a wrong drone would read as an offset.
        both &= np.linalg.norm(np.where(both[:, None], residual, 0.0), axis=1) <= settings.gate_m
        vv += float(np.einsum("gi,gi->", velocity[both], velocity[both]))
        vr += float(np.einsum("gi,gi->", velocity[both], residual[both]))
    return -vr / vv if vv >= settings.min_clock_motion else None


def _register_on_shared_clock(reference: RigTracks, other: RigTracks, settings: RegistrationSettings
                              ) -> tuple[Registration, _Problem, list[tuple[int, int]]]:
    """Steps 1-4 of the module's text: the fit, the resampled tracks it rests on and its pairs."""
    problem = _Problem(reference, other, settings)
    rotation, translation = max(problem.hypotheses(), key=lambda fit: problem.score(*fit))
    pairs: list[tuple[int, int]] = []
    for _ in range(10):
        new_pairs = problem.associate(rotation, translation)
        matched = len({a for a, _ in new_pairs})
        if matched < settings.min_tracks:
            raise ValueError(f"only {matched} reference track(s) have a track of the other rig within gate_m="
                             f"{settings.gate_m} m under the best fit: need min_tracks={settings.min_tracks} tracks "
                             "that both rigs see at the same times")
        if new_pairs == pairs:
            break
        pairs = new_pairs
        source, target = _point_pairs(problem.reference, problem.other, pairs)
        if line_spread_m(target) < settings.min_spread_m:
            raise problem.degenerate_error(f"the {len(pairs)} common tracks")
        rotation, translation, keep = _trimmed_fit(source, target, settings.trim_factor)
    residuals = np.linalg.norm(_transformed(source[keep], rotation, translation) - target[keep], axis=1)
    return Registration(
        rotation=rotation, translation=translation, rms_residual_m=float(np.sqrt(np.mean(residuals ** 2))),
        point_pairs=int(keep.sum()),
        track_pairs=tuple((problem.reference_ids[a], problem.other_ids[b]) for a, b in pairs)), problem, pairs

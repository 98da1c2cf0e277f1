"""Several rigs on one swarm: the fused world tracks scored against truth, next to each rig alone.

Each rig of a multi-rig scenario is recorded through the real pipeline on its own (camera,
detector, triangulator and tracker processes for that rig, lossless, frames 0..N-1): the
simulator draws the same swarm for every rig, so frame k of each recording is the same instant.
The fusion is then run offline on the recorded points, frame by frame, exactly as the fusion
service runs it (``swarmtrack_fusion.core.WorldTracker``), and so is every peer that can take
several rigs (Stone Soup's sequential multi-sensor updates).

Truth for the fused view: every drone that at least one rig sees (in both of its images); for a
rig alone: the drones that rig sees, as in the one-rig evaluation.

The crisscross pair family (``crisscross_pair``): fast swarms on straight paths through the
centre, where drones pass in front of each other along a rig's line of sight, watched by two rigs
at 90 degrees; drawn per seed like ``family.member`` (its own generator and ranges).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from swarmtrack_camera.sim import load_scenario
from swarmtrack_fusion.core import RigPoints, WorldTracker
from swarmtrack_shared import schemas
from swarmtrack_tracker.core import TrackStatus

from .evaluate import DEFAULT_GATE_M, DEFAULT_WARMUP_FRAMES, Recording, TrackerScore, score_outputs, tracks_frame
from .peers import OursTracker, PointsFrame, TrackedFrame

PAIR_RANGES: dict[str, tuple[float, float]] = {
    "n_drones": (12, 24),
    "speed_mps": (1.5, 2.5),
    "edge_m": (2.0, 3.0),
    "crossing_radius_m": (0.3, 0.6),
    "distance_edges": (1.5, 2.0),
    "azimuth_deg": (-180.0, 180.0),
    "elevation_deg": (0.0, 20.0),
}


def crisscross_pair(seed: int) -> dict:
    """Scenario document of the crisscross pair family's member ``seed`` (two rigs at 90 degrees)."""
    rng = np.random.default_rng([29, seed])

    def draw(key: str, digits: int = 2) -> float:
        low, high = PAIR_RANGES[key]
        return round(float(rng.uniform(low, high)), digits)

    n = int(rng.integers(PAIR_RANGES["n_drones"][0], PAIR_RANGES["n_drones"][1] + 1))
    edge, speed = draw("edge_m"), draw("speed_mps")
    azimuth, elevation = draw("azimuth_deg", 1), draw("elevation_deg", 1)
    return {
        "name": f"crisscross_pair_s{seed}",
        "seed": int(rng.integers(0, 2**31 - 1)),
        "n_drones": n,
        "fps": 25.0,
        "duration_s": 30.0,
        "volume": {"size_m": edge},
        "motion": {"type": "crisscross", "speed_mps": speed, "crossing_radius_m": draw("crossing_radius_m"),
                   "max_elevation_deg": 30.0},
        "camera": {"distance_m": round(edge * draw("distance_edges"), 2), "elevation_deg": elevation},
        "rigs": [{"rig_id": "rig0", "azimuth_deg": azimuth},
                 {"rig_id": "rig1", "azimuth_deg": round((azimuth + 90.0 + 180.0) % 360.0 - 180.0, 1)}],
        "background": {"type": "clouds"},
        "noise": {"sigma": 2.0},
    }


def record_rigs(scenario_path: Path, workdir: Path, frames: int, backend: dict | None = None,
                speed: float = 0.0) -> dict[str, Recording]:
    """Every rig of a scenario recorded on its own (see the module docstring): rig id -> Recording."""
    from .run import record  # the pipeline's imports only where runs are recorded

    rigs = load_scenario(scenario_path).rig_ids
    return {rig: record(scenario_path, Path(workdir) / rig, frames, speed=speed, backend=backend, rig_id=rig)
            for rig in rigs}


def union_truth(truths: dict[str, dict[int, schemas.TruthMsg]]) -> dict[int, schemas.TruthMsg]:
    """Per seq, the truth with every drone some rig sees in both its images (the fused view's),
    from each rig's truth messages by seq."""
    first, *others = truths.values()
    out = {}
    for seq, msg in first.items():
        seen = {d.id: d for d in msg.drones if d.box_left is not None and d.box_right is not None}
        for truth in others:
            for d in truth[seq].drones if seq in truth else ():
                if d.box_left is not None and d.box_right is not None:
                    seen.setdefault(d.id, d)
        unseen = [d for d in msg.drones if d.id not in seen]
        out[seq] = msg.model_copy(update={"drones": list(seen.values()) + unseen})
    return out


class FusedOurs:
    """Our fusion (the service's WorldTracker) as a multi-rig peer: ``update_rigs`` takes each
    rig's PointsFrame of one instant and reports what the service publishes (confirmed and lost
    tracks; ``statuses`` to choose)."""

    name = "ours-fused"

    def __init__(self, statuses: tuple[str, ...] = ("confirmed", "lost"), **world) -> None:
        world.setdefault("reference_rig", "rig0")  # the service's: the first rig of its list
        self.world = WorldTracker(**world)
        self.last_snapshot = None  # the WorldTracker's snapshot of the last update_rigs
        self._statuses = np.array([int(TrackStatus[s.upper()]) for s in statuses])

    def update_rigs(self, frames: list[PointsFrame]) -> TrackedFrame:
        sets = [RigPoints(f"rig{k}", f.t, f.positions, f.covariances, f.scores, np.zeros(len(f.scores), np.int64))
                for k, f in enumerate(frames)]  # the class does not enter the scores
        snap = self.last_snapshot = self.world.update(frames[0].t, sets)
        live = snap.reported & np.isin(snap.status, self._statuses)
        return TrackedFrame(snap.ids[live].astype(np.int64), snap.positions[live])


@dataclass(frozen=True)
class MultiRigScore:
    scenario: str
    rigs: tuple[str, ...]
    frames_scored: int
    fused: dict[str, TrackerScore]  # tracker name -> its score on the fused view
    per_rig: dict[str, dict[str, TrackerScore]]  # rig -> tracker name -> score on that rig alone

    def as_dict(self) -> dict:
        return {"scenario": self.scenario, "rigs": list(self.rigs), "frames_scored": self.frames_scored,
                "fused": {k: v.as_dict() for k, v in self.fused.items()},
                "per_rig": {rig: {k: v.as_dict() for k, v in scores.items()} for rig, scores in self.per_rig.items()}}


def score_multirig(scenario: str, recordings: dict[str, Recording], fused_trackers: dict[str, object] | None = None,
                   rig_trackers: dict[str, callable] | None = None, gate_m: float = DEFAULT_GATE_M,
                   warmup_frames: int = DEFAULT_WARMUP_FRAMES, late_frames: dict[str, int] | None = None) -> MultiRigScore:
    """Score every fused tracker (``update_rigs(frames)``, each rig's PointsFrame of one instant) on the union truth, and each rig's
    published tracks and ``rig_trackers`` (name -> factory of a fresh one-rig FrameTracker) on
    that rig alone, on the same frames (those every recording has, after the warm-up).

    ``late_frames`` (rig -> n) injects a clock offset into the fused view: that rig's points of
    frame seq - n arrive as frame seq's (its stamps n / fps late); each rig alone is scored as
    recorded."""
    late_frames = late_frames or {}
    if unknown := set(late_frames) - set(recordings):
        raise ValueError(f"late_frames names rigs that are not recorded: {sorted(unknown)}")
    common = common_seqs(recordings)
    seqs = [s for s in common if s >= min(common, default=0) + warmup_frames]
    if not seqs:
        raise ValueError(f"{scenario}: no frame that every rig recorded")
    truth = union_truth({rig: rec.truth for rig, rec in recordings.items()})
    fused = {}
    for name, tracker in (fused_trackers or {"ours-fused": FusedOurs()}).items():
        outputs, times = {}, []
        for seq in common:
            frames = one_instant([_late_frame(rec, seq, late_frames.get(rig, 0)) for rig, rec in recordings.items()])
            started = time.perf_counter()
            outputs[seq] = tracker.update_rigs(frames)
            times.append((time.perf_counter() - started) * 1e3)
        score = score_outputs(name, truth, outputs, seqs, gate_m)
        fused[name] = _timed(score, times)
    per_rig = {}
    for rig, rec in recordings.items():
        scores = {"ours (bus)": score_outputs("ours (bus)", rec.truth,
                                              {s: tracks_frame(m) for s, m in rec.tracks.items()}, seqs, gate_m)}
        for name, make in ({"ours": OursTracker} if rig_trackers is None else rig_trackers).items():
            tracker, outputs, times = make(), {}, []
            for seq in common:
                started = time.perf_counter()
                outputs[seq] = tracker.update(PointsFrame.from_message(rec.points[seq]))
                times.append((time.perf_counter() - started) * 1e3)
            scores[name] = _timed(score_outputs(name, rec.truth, outputs, seqs, gate_m), times)
        per_rig[rig] = scores
    return MultiRigScore(scenario, tuple(recordings), len(seqs), fused, per_rig)


def common_seqs(recordings: dict[str, Recording]) -> list[int]:
    """The frames every recording has both points and truth of, in order."""
    return sorted(set.intersection(*(set(r.points) & set(r.truth) for r in recordings.values())))


def _late_frame(recording: Recording, seq: int, late: int) -> PointsFrame:
    """The rig's frame seq, showing what it saw ``late`` frames before (none before its first)."""
    message = recording.points[seq]
    if late:
        seen = recording.points.get(seq - late)
        points = seen.points if seen is not None else []
        message = message.model_copy(update={"points": points})
    return PointsFrame.from_message(message)


def one_instant(frames: list[PointsFrame]) -> list[PointsFrame]:
    """Every rig's frame of one seq, on the first rig's clock. The rigs are recorded one after the
    other (``record_rigs``), so their capture times differ by the recordings' starts (minutes),
    while frame k of each is the same simulated instant; a fused tracker that orders scans by
    time (Stone Soup) would otherwise go back and forth in time between the rigs' scans."""
    return [dataclasses.replace(frame, t=frames[0].t) for frame in frames]


def _timed(score: TrackerScore, times_ms: list[float]) -> TrackerScore:
    return dataclasses.replace(score, ms_per_frame=float(np.mean(times_ms)),
                               ms_per_frame_p95=float(np.percentile(times_ms, 95)))

"""benchmarks/tracker_experiments.py: the designs compared with the shipped tracker behave as
they claim, so the comparison identity_study.py reports is of what it names."""

import importlib.util
import sys

import numpy as np
import pytest

from swarmtrack_eval import doctables
from swarmtrack_tracker.core import Tracker3D, TrackerConfig, TrackStatus

BENCHMARKS = doctables.ROOT / "benchmarks"
FRAME_DT = 0.04


@pytest.fixture(scope="module")
def experiments():
    sys.path.insert(0, str(BENCHMARKS))  # identity_study imports it by name, as its script does
    try:
        spec = importlib.util.spec_from_file_location("tracker_experiments", BENCHMARKS / "tracker_experiments.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(BENCHMARKS))


def turning_swarm(rng, frames=80, count=6):
    """count targets flying straight, then turning at 6 m/s^2 from frame 40 on: per frame the
    truth (count, 3), measured positions, covariances and scores, every 7th frame a target missed."""
    start = rng.uniform(-1.0, 1.0, (count, 3))
    velocity = rng.normal(size=(count, 3))
    velocity *= 1.0 / np.linalg.norm(velocity, axis=1, keepdims=True)
    position = start.copy()
    noise = np.array([0.01, 0.01, 0.03])
    for frame in range(frames):
        if frame >= 40:  # centripetal acceleration in the x-y plane
            turn = np.stack([-velocity[:, 1], velocity[:, 0], np.zeros(count)], axis=1)
            turn *= 6.0 / np.maximum(np.linalg.norm(turn, axis=1, keepdims=True), 1e-9)
            velocity = velocity + FRAME_DT * turn
        position = position + FRAME_DT * velocity
        seen = np.arange(count) != frame % 7
        measured = position[seen] + rng.normal(0.0, noise, (int(seen.sum()), 3))
        yield position.copy(), measured, np.tile(np.diag(noise**2), (measured.shape[0], 1, 1)), np.full(measured.shape[0], 0.9)


def test_an_imm_of_one_mode_is_the_shipped_tracker(experiments):
    """With one mode at accel_std the IMM's mixing is the identity: the same tracks, ids and
    states as Tracker3D through straight flight, turns and missed frames."""
    config = TrackerConfig()
    shipped, imm = Tracker3D(config), experiments.IMMTracker3D(config, accel_stds=(config.accel_std,))
    for frame, (_, positions, covariances, scores) in enumerate(turning_swarm(np.random.default_rng(1))):
        ours, theirs = shipped.update(frame * FRAME_DT, positions, covariances, scores), \
            imm.update(frame * FRAME_DT, positions, covariances, scores)
        np.testing.assert_array_equal(ours.ids, theirs.ids)
        np.testing.assert_array_equal(ours.status, theirs.status)
        np.testing.assert_allclose(theirs.positions, ours.positions, atol=1e-9)
        np.testing.assert_allclose(theirs.covariances, ours.covariances, atol=1e-12)


def test_the_imm_moves_its_weight_to_the_manoeuvre_mode_in_a_turn(experiments):
    """Two modes, 1 and 10 m/s^2, the adaptation off: in straight flight the quiet mode carries
    most of the weight; in a 6 m/s^2 turn, the manoeuvre mode."""
    imm = experiments.IMMTracker3D(TrackerConfig(adaptive_accel_max_scale=None), accel_stds=(1.0, 10.0))
    manoeuvre_weight = {}
    for frame, (_, positions, covariances, scores) in enumerate(turning_swarm(np.random.default_rng(2))):
        imm.update(frame * FRAME_DT, positions, covariances, scores)
        confirmed = imm._status == TrackStatus.CONFIRMED
        if frame >= 25:
            manoeuvre_weight[frame] = float(imm._mode_probs[confirmed, 1].mean())
    straight = np.mean([manoeuvre_weight[f] for f in range(25, 40)])
    turning = np.mean([manoeuvre_weight[f] for f in range(55, 80)])
    assert straight < 0.2 and turning > 0.5, (straight, turning)


def test_joint_association_gives_a_confirmed_track_its_weak_box_and_the_strong_one_to_a_lost_neighbour(experiments):
    """A confirmed track A beside a lost track B; this frame A's drone has a weak box and B's a
    strong one that A's gate also holds, and A's small covariance makes it the cheaper pair.
    Tracker3D's stages give the strong box to A (B stays lost, A's drone unmatched); the joint
    assignment gives the weak box to A and the strong one to B: two pairs, not one."""
    config = TrackerConfig(coast_velocity_half_life_s=None)
    cov = np.diag([0.02, 0.02, 0.08]) ** 2
    a, b = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.28])
    outcome = {}
    for name, tracker in (("shipped", Tracker3D(config)), ("joint", experiments.JointAssociationTracker3D(config))):
        for frame in range(10):  # both drones hover, measured: A and B confirmed
            tracker.update(frame * FRAME_DT, np.stack([a, b]), np.stack([cov, cov]), np.array([0.9, 0.9]))
        for frame in range(10, 16):  # B's drone is hidden and drifts off its track
            tracker.update(frame * FRAME_DT, a[None], cov[None], np.array([0.9]))
        snap = tracker.update(16 * FRAME_DT, np.stack([a, b + [0.0, 0.0, -0.1]]), np.stack([cov, cov]),
                              np.array([0.3, 0.9]))
        outcome[name] = {int(i): int(d) for i, d in zip(snap.ids, snap.det_index)}
    assert outcome["shipped"] == {1: 1, 2: -1}
    assert outcome["joint"] == {1: 0, 2: 1}


def test_identity_study_variants_build_the_named_design(experiments):
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec = importlib.util.spec_from_file_location("identity_study", BENCHMARKS / "identity_study.py")
        study = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(study)
        for name in ("imm", "imm_1_6", "imm_adaptive", "joint_association", "default"):
            core = study._ours(study.VARIANTS[name])._tracker
            expected = {"imm": "IMMTracker3D", "joint": "JointAssociationTracker3D"}.get(name.split("_")[0], "Tracker3D")
            assert type(core).__name__ == expected
        assert study._ours(study.VARIANTS["imm"])._tracker.config.adaptive_accel_max_scale is None
        with pytest.raises(ValueError, match="unknown experiment 'ekf'"):
            study._ours({"experiment": {"kind": "ekf"}})
    finally:
        sys.path.remove(str(BENCHMARKS))

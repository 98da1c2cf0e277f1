"""Registration of a rig's pose from the tracks two rigs share: the numerical core on synthetic
swarms, the ``swarmtrack register`` command on files (its own process too) and on a real API."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass

import httpx
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from swarmtrack_shared import bus, keys, schemas
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.testing import client_session, free_port

from swarmtrack_fusion import register_cli
from swarmtrack_fusion.registration import (RegistrationSettings, TrackSeries, fit_rigid, register, registered_rig,
                                            tracks_from_samples)

FRAME_S = 0.04  # 25 Hz
NOISE_M = 0.01
T0 = 1000.0


def flight_paths(rng: np.random.Generator, drones: int, times: np.ndarray) -> np.ndarray:
    """(drones, T, 3) smooth random world paths inside a 2 m cube: two sine waves an axis about a random centre."""
    centre = rng.uniform(-0.5, 0.5, (drones, 1, 3))
    freq, phase = rng.uniform(0.1, 0.4, (drones, 2, 1, 3)), rng.uniform(0, 2 * np.pi, (drones, 2, 1, 3))
    amplitude = rng.uniform(0.1, 0.25, (drones, 2, 1, 3))
    return centre + (amplitude * np.sin(2 * np.pi * freq * times[None, None, :, None] + phase)).sum(axis=1)


@dataclass
class Scene:
    """Rig A sees drones in the world frame, rig B the same drones in its own frame: p_world = R @ p_B + t."""

    rotation: np.ndarray  # (3, 3) world_from_B
    translation: np.ndarray  # (3,)
    reference: dict[int, TrackSeries]
    other: dict[int, TrackSeries]
    drone_of: dict[tuple[str, int], int]  # (rig, track id) -> drone index

    def pairs_are_right(self, track_pairs) -> bool:
        return all(self.drone_of[("A", a)] == self.drone_of[("B", b)] for a, b in track_pairs)


def observe(paths_of, drones, times, rng, rig, to_rig, drone_of, drop=0.0) -> dict[int, TrackSeries]:
    """Each drone's noisy track at ``times`` (a fraction ``drop`` of the samples missing), under a
    random id of this rig."""
    tracks = {}
    for drone, track_id in zip(drones, rng.choice(np.arange(1, 10_000), len(drones), replace=False)):
        kept = rng.random(len(times)) >= drop
        kept[[0, -1]] = True
        positions = to_rig(paths_of(times)[drone]) + rng.normal(0.0, NOISE_M, (len(times), 3))
        tracks[int(track_id)] = TrackSeries(times[kept], positions[kept])
        drone_of[(rig, int(track_id))] = drone
    return tracks


def make_scene(seed: int, drones: int = 10, only_a=(0,), only_b=(9,), formations: bool = False, drop: float = 0.05,
               duration_s: float = 5.0) -> Scene:
    """10 drones over 5 s at 25 Hz; A misses ``only_b``, B misses ``only_a``; B samples 17 ms after A
    and misses a few frames; with ``formations`` drones fly in twos, the second 0.5 m beside the
    first on the same path (speed profiles alike)."""
    rng = np.random.default_rng(seed)
    leaders = drones // 2 if formations else drones

    def paths_of(times):
        paths = flight_paths(np.random.default_rng(seed + 1000), leaders, times)
        if formations:
            paths = np.concatenate([paths, paths + np.array([0.5, 0.0, 0.0])])
        return paths

    rotation = Rotation.random(random_state=seed).as_matrix()
    translation = rng.uniform(-3.0, 3.0, 3)
    times_a = T0 + np.arange(round(duration_s / FRAME_S)) * FRAME_S
    drone_of: dict = {}
    reference = observe(paths_of, [d for d in range(drones) if d not in only_b], times_a, rng, "A", lambda p: p,
                        drone_of)
    other = observe(paths_of, [d for d in range(drones) if d not in only_a], times_a + 0.017, rng, "B",
                    lambda p: (p - translation) @ rotation, drone_of, drop)
    return Scene(rotation, translation, reference, other, drone_of)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0))))


def assert_recovers(scene: Scene, registration, common: int) -> None:
    assert angle_deg(registration.rotation, scene.rotation) < 0.5
    assert np.linalg.norm(registration.translation - scene.translation) < 0.02
    assert np.linalg.det(registration.rotation) == pytest.approx(1.0)
    assert len(registration.track_pairs) == common and scene.pairs_are_right(registration.track_pairs)
    # Both rigs' noise (B's thinned by interpolation): about sqrt(3 * (1 + 0.56)) cm in 3D.
    assert 0.015 < registration.rms_residual_m < 0.03


# ---- the numerical core --------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_recovers_the_transform_of_a_shuffled_swarm(seed):
    """Ids shuffled, a drone only in each rig, B's samples between A's and some missing, a brief
    clutter track in B: R within 0.5 deg, t within 2 cm, every pair right, residual at the noise."""
    scene = make_scene(seed)
    clutter = T0 + 2.0 + np.arange(10) * FRAME_S  # 0.4 s: too brief to count
    scene.other[77_777] = TrackSeries(clutter, np.random.default_rng(seed).uniform(-1, 1, (10, 3)))
    registration = register(scene.reference, scene.other)
    assert_recovers(scene, registration, common=8)
    assert 77_777 not in {b for _, b in registration.track_pairs}
    assert registration.point_pairs > 8 * 100  # 125 frames a track, a few missing or trimmed
    world = registration.apply(np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]))
    np.testing.assert_allclose(world, np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]) @ scene.rotation.T
                               + scene.translation, atol=0.03)


@pytest.mark.parametrize("seed", range(3))
def test_a_rig_whose_clock_runs_late_is_registered_with_its_offset(seed):
    """B stamps t + 0.12 s what it saw at t: the offset is found (within 5 ms), the fit is as good
    as on a shared clock; taken as shared, the same tracks leave a residual of speed x 0.12 s and
    a worse fit. On a shared clock the estimate is about 0."""
    scene = make_scene(seed)
    shared = register(scene.reference, scene.other)
    assert abs(shared.clock_offset_s) < 0.004, shared.clock_offset_s
    late_s = 0.12
    scene.other = {track_id: TrackSeries(series.times_s + late_s, series.positions_m)
                   for track_id, series in scene.other.items()}
    registration = register(scene.reference, scene.other)
    assert registration.clock_offset_s == pytest.approx(late_s, abs=0.005)
    assert_recovers(scene, registration, common=8)
    as_shared = register(scene.reference, scene.other, RegistrationSettings(estimate_clock_offset=False))
    assert as_shared.clock_offset_s is None
    assert as_shared.rms_residual_m > 1.5 * registration.rms_residual_m, (as_shared, registration)
    with pytest.raises(ValueError, match="max_clock_offset_s"):
        register(scene.reference, scene.other, RegistrationSettings(max_clock_offset_s=0.05))


def test_drones_that_hardly_move_leave_the_clock_offset_unknown():
    scene = make_scene(0)
    registration = register(scene.reference, scene.other, RegistrationSettings(min_clock_motion=1e6))
    assert registration.clock_offset_s is None
    assert_recovers(scene, registration, common=8)


@pytest.mark.parametrize("seed", range(3))
def test_wrong_speed_pairs_and_glitches_do_not_move_the_fit(seed):
    """Drones in twos on one path (the speed profiles cannot tell twins apart, so the speed
    assignment pairs some wrongly) and 3 % of B's samples off by 0.6 m (a wrong detection): the
    geometric re-association fixes the pairs and the trimmed fit ignores the glitches."""
    scene = make_scene(seed, formations=True, only_a=(), only_b=())
    rng = np.random.default_rng(seed)
    for track_id, series in list(scene.other.items()):
        glitch = rng.random(len(series.times_s)) < 0.03
        positions = series.positions_m.copy()
        positions[glitch] += rng.choice([-0.6, 0.6], (glitch.sum(), 3))
        scene.other[track_id] = TrackSeries(series.times_s, positions)
    registration = register(scene.reference, scene.other)
    assert_recovers(scene, registration, common=10)


def test_too_few_common_tracks_is_an_error_naming_what_is_missing():
    scene = make_scene(0, drones=4, only_a=(0,), only_b=(1,))  # two drones seen by both
    with pytest.raises(ValueError, match=r"only 2 reference track\(s\).*min_tracks=3"):
        register(scene.reference, scene.other)
    with pytest.raises(ValueError, match=r"the other rig has 1 track\(s\).*min_tracks=3"):
        register(scene.reference, dict(list(scene.other.items())[:1]))


def test_rigs_without_common_time_are_an_error():
    scene = make_scene(0)
    later = {i: TrackSeries(s.times_s + 60.0, s.positions_m) for i, s in scene.other.items()}
    with pytest.raises(ValueError, match="share 0.00 s.*share a clock"):
        register(scene.reference, later)


def test_drones_on_one_line_are_a_degenerate_fit():
    """Every drone flies back and forth along one line: the rotation about it is undetermined."""
    times = T0 + np.arange(125) * FRAME_S
    direction = np.array([0.6, 0.8, 0.0])
    rotation, translation = Rotation.from_euler("z", 30, degrees=True).as_matrix(), np.array([1.0, 0.0, 0.0])
    reference, other = {}, {}
    for drone in range(6):
        along = 0.3 * drone + 0.5 * np.sin(2 * np.pi * (0.2 + 0.05 * drone) * times + drone)
        world = along[:, None] * direction
        reference[drone + 1] = TrackSeries(times, world)
        other[drone + 50] = TrackSeries(times, (world - translation) @ rotation)
    with pytest.raises(ValueError, match="degenerate.*one line"):
        register(reference, other)


def test_fit_rigid_is_a_proper_rotation_even_for_mirrored_points():
    """Points and their mirror image: the best fit is still a rotation (det +1), never a reflection."""
    points = np.random.default_rng(0).normal(size=(20, 3))
    rotation, _ = fit_rigid(points, points * np.array([1.0, 1.0, -1.0]))
    assert np.linalg.det(rotation) == pytest.approx(1.0)


def test_settings_are_checked():
    with pytest.raises(ValueError, match="gate_m must be > 0"):
        RegistrationSettings(gate_m=0.0)
    with pytest.raises(ValueError, match="min_tracks must be >= 1"):
        RegistrationSettings(min_tracks=0)


def test_registered_rig_composes_the_fit_with_its_pose():
    """A rig that published positions through a guessed pose: after registration its pose maps
    its camera's points onto the world."""
    rng = np.random.default_rng(3)
    true_rig = StereoRig.looking_at(distance_m=4.0, azimuth_deg=90.0, elevation_deg=20.0, rig_id="rigB")
    guessed = StereoRig(rig_id="rigB")  # identity pose
    times = T0 + np.arange(125) * FRAME_S
    paths = flight_paths(rng, 8, times)
    reference = {i + 1: TrackSeries(times, p) for i, p in enumerate(paths)}
    other = {i + 20: TrackSeries(times, guessed.camera_to_world(true_rig.world_to_camera(p))) for i, p in enumerate(paths)}
    registered = registered_rig(guessed, register(reference, other))
    assert angle_deg(registered.R_world_from_left, true_rig.R_world_from_left) < 1e-6
    np.testing.assert_allclose(registered.position_world_m, true_rig.position_world_m, atol=1e-6)
    assert registered.model_dump(exclude={"rotation_world_from_left", "position_world_m"}) == \
        guessed.model_dump(exclude={"rotation_world_from_left", "position_world_m"})


def test_tracks_from_samples_orders_each_track():
    tracks = tracks_from_samples([(2, 1.0, (1, 1, 1)), (2, 0.0, (0, 0, 0)), (5, 3.0, (5, 5, 5)), (2, 1.0, (2, 2, 2))])
    np.testing.assert_array_equal(tracks[2].times_s, [0.0, 1.0])
    np.testing.assert_array_equal(tracks[2].positions_m, [[0, 0, 0], [2, 2, 2]])
    assert set(tracks) == {2, 5}


# ---- the command ---------------------------------------------------------------------------------
def tracks_messages(rig_id: str, tracks: dict[int, TrackSeries]) -> list[schemas.TracksMsg]:
    """The rig's tracks as the tracker publishes them: one TracksMsg a capture time."""
    by_time: dict[float, list[schemas.Track]] = {}
    for track_id, series in tracks.items():
        for t, p in zip(series.times_s, series.positions_m):
            by_time.setdefault(float(t), []).append(schemas.Track(
                id=track_id, status="confirmed", predicted=False, position=tuple(p), velocity=(0.0, 0.0, 0.0),
                covariance=((1e-4, 0, 0), (0, 1e-4, 0), (0, 0, 1e-4)), age=10, hits=10, last_seen_s=float(t)))
    return [schemas.TracksMsg(rig_id=rig_id, seq=seq, capture_time_s=t, producer="tracker-0", tracks=by_time[t])
            for seq, t in enumerate(sorted(by_time))]


def rig_scene(seed: int) -> tuple[Scene, StereoRig, StereoRig]:
    """A scene whose rig B frame is that of a real rig pose: (scene, B's true rig, B's rig file as
    guessed, the identity); B publishes positions in its guessed pose's frame, the camera's."""
    scene = make_scene(seed)
    true_rig = StereoRig(rig_id="rigB", rotation_world_from_left=tuple(map(tuple, scene.rotation)),
                         position_world_m=tuple(scene.translation))
    return scene, true_rig, StereoRig(rig_id="rigB")


def write_jsonl(path, messages) -> None:
    path.write_text("".join(m.model_dump_json() + "\n" for m in messages))


def assert_rig_file_maps_b_onto_a(path, true_rig: StereoRig) -> None:
    registered = StereoRig.from_file(path)
    assert angle_deg(registered.R_world_from_left, true_rig.R_world_from_left) < 0.5
    camera_points = np.random.default_rng(0).uniform(-1.0, 1.0, (20, 3))
    np.testing.assert_allclose(registered.camera_to_world(camera_points), true_rig.camera_to_world(camera_points),
                               atol=0.03)


def test_register_command_on_json_lines_files(tmp_path, capsys):
    """Two files of TracksMsg lines, one a rig: the written rig file's pose maps B's points onto A's."""
    scene, true_rig, guessed = rig_scene(1)
    write_jsonl(tmp_path / "a.jsonl", tracks_messages("rigA", scene.reference))
    write_jsonl(tmp_path / "b.jsonl", tracks_messages("rigB", scene.other))
    guessed.to_file(tmp_path / "rigB.json")
    code = register_cli.main(["--reference", "rigA", "--rig-file", str(tmp_path / "rigB.json"),
                              "--out", str(tmp_path / "rigB.registered.json"),
                              "--tracks", str(tmp_path / "a.jsonl"), str(tmp_path / "b.jsonl")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert_rig_file_maps_b_onto_a(tmp_path / "rigB.registered.json", true_rig)
    assert "registered rigB onto rigA: RMS residual 0.0" in out and point_pairs_printed(out, 8) > 900
    offset_ms = float(re.search(r"rigB's clock: ([+-]\d+) ms off rigA's", out).group(1))
    assert abs(offset_ms) <= 4, out  # the scene's rigs share a clock


def test_swarmtrack_register_as_a_process_on_a_recording(tmp_path):
    """``swarmtrack register`` (the launcher, its own process) on one MCAP recording of both rigs'
    tracks as ``swarmtrack record`` writes it; the out file defaults beside the rig file."""
    from swarmtrack_cli.mcap_io import RecordingWriter

    scene, true_rig, guessed = rig_scene(2)
    writer = RecordingWriter(tmp_path / "run.mcap")
    writer.open({"rig": "*", "topics": "tracks"})
    messages = sorted(tracks_messages("rigA", scene.reference) + tracks_messages("rigB", scene.other),
                      key=lambda m: m.capture_time_s)
    for n, message in enumerate(messages):
        writer.add("tracks", keys.tracks(message.rig_id), int(1e9 * T0) + n, *schemas.encode(message))
    writer.finish({})
    guessed.to_file(tmp_path / "rigB.json")
    done = subprocess.run([sys.executable, "-m", "swarmtrack_cli.launcher", "register", "--reference", "rigA",
                           "--rig-file", str(tmp_path / "rigB.json"), "--tracks", str(tmp_path / "run.mcap")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "RMS residual" in done.stdout and "written to" in done.stdout
    assert_rig_file_maps_b_onto_a(tmp_path / "rigB.registered.json", true_rig)


def test_register_command_failures_exit_non_zero_with_the_reason(tmp_path, capsys):
    scene = make_scene(0, drones=4, only_a=(0,), only_b=(1,))
    write_jsonl(tmp_path / "both.jsonl", tracks_messages("rigA", scene.reference) + tracks_messages("rigB", scene.other))
    StereoRig(rig_id="rigB").to_file(tmp_path / "rigB.json")
    base = ["--reference", "rigA", "--rig-file", str(tmp_path / "rigB.json"), "--tracks", str(tmp_path / "both.jsonl")]
    assert register_cli.main(base) == 1
    assert "cannot register rigB onto rigA: only 2 reference track(s)" in capsys.readouterr().err
    assert not (tmp_path / "rigB.registered.json").exists()
    assert register_cli.main([*base[:4], "--rig", "rigC", *base[4:]]) == 2
    assert "describes rig rigB, not rigC" in capsys.readouterr().err
    assert register_cli.main(["--reference", "rigX", *base[2:]]) == 2
    assert "no confirmed track states of rig rigX" in capsys.readouterr().err
    (tmp_path / "bad.jsonl").write_text('{"hello": 1}\n')
    assert register_cli.main([*base[:-1], str(tmp_path / "bad.jsonl")]) == 2
    assert "bad.jsonl:1: not a TracksMsg or history state" in capsys.readouterr().err


# ---- through a real API ----------------------------------------------------------------------------
def _api_env(port: int, router_endpoint: str, db_path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SWARMTRACK_")}
    env.update(SWARMTRACK_API_PORT=str(port), SWARMTRACK_API_DB_PATH=str(db_path),
               SWARMTRACK_API_BUS__CONNECT=f'["{router_endpoint}"]', SWARMTRACK_API_WRITER__FLUSH_INTERVAL_S="0.05",
               SWARMTRACK_API_STALE_AFTER_S="600")  # the rigs' tracks stay current for the default window
    return env


def _health(base: str) -> dict | None:
    try:
        return httpx.get(f"{base}/health", timeout=1.0).json()
    except httpx.HTTPError:
        return None


def point_pairs_printed(out: str, track_pairs: int) -> int:
    found = re.search(rf"over (\d+) point pairs of {track_pairs} track pairs", out)
    assert found, out
    return int(found[1])


def test_register_command_on_a_running_api(router_endpoint, tmp_path, capsys, monkeypatch):
    """The API (its own process) stores both rigs' tracks published on the bus; the command reads
    the last seconds of its history, page by page, and registers B; a window over --max-states is refused."""
    scene, true_rig, guessed = rig_scene(3)
    messages = tracks_messages("rigA", scene.reference) + tracks_messages("rigB", scene.other)
    states = sum(len(m.tracks) for m in messages)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "swarmtrack_api"], env=_api_env(port, router_endpoint,
                                                                                   tmp_path / "history.sqlite3"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{port}"
    try:
        assert bus.wait_for(lambda: _health(base) is not None, 30.0, 0.1), "the API did not start"
        with client_session(router_endpoint) as session:
            publishers = {rig: bus.declare_publisher(session, keys.tracks(rig)) for rig in ("rigA", "rigB")}
            assert bus.wait_for(lambda: all(p.matching_status.matching for p in publishers.values()), 15.0)
            for message in messages:
                payload, attachment = schemas.encode(message)
                publishers[message.rig_id].put(payload, attachment=attachment)
            assert bus.wait_for(lambda: _health(base)["db_rows"] == states, 30.0, 0.1), _health(base)
        guessed.to_file(tmp_path / "rigB.json")
        monkeypatch.setattr(register_cli, "HISTORY_PAGE", 500)  # several pages a rig
        argv = ["--reference", "rigA", "--rig-file", str(tmp_path / "rigB.json"), "--api", base]
        assert register_cli.main(argv) == 0, capsys.readouterr()
        assert point_pairs_printed(capsys.readouterr().out, 8) > 900  # every page read: all 5 s
        assert_rig_file_maps_b_onto_a(tmp_path / "rigB.registered.json", true_rig)
        assert register_cli.main([*argv, "--max-states", "600"]) == 2
        assert "more than 600 states" in capsys.readouterr().err
    finally:
        proc.terminate()
        output, _ = proc.communicate(timeout=20)
    assert "Traceback" not in output, output
    assert json.loads((tmp_path / "rigB.registered.json").read_text())["rig_id"] == "rigB"

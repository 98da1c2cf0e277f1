"""Registration of a rig whose clock is off: the pose and offset ``swarmtrack register``'s fit
finds, with the clock offset estimated and with the clocks taken as shared.

    python benchmarks/bench_registration.py [--seeds 0 1 2 3 4] [--offsets-ms 0 40 120 300]

Each seed is a swarm of 10 drones on smooth random paths in a 2 m cube (speeds up to about
0.6 m/s) over 5 s at 25 Hz, seen by rig A in the world frame and by rig B in its own (a random
rotation, a translation of up to 3 m), 1 cm of noise on every position, 5 % of B's samples
missing, one drone only each rig sees; B stamps t + offset what it saw at t. Prints, per seed
and offset, the offset found, the RMS residual and the rotation's and translation's errors.
"""

from __future__ import annotations

import argparse
import platform

import numpy as np
from scipy.spatial.transform import Rotation
from swarmtrack_fusion.registration import RegistrationSettings, TrackSeries, register

FRAME_S, NOISE_M, DRONES, DURATION_S = 0.04, 0.01, 10, 5.0


def scene(seed: int, offset_s: float) -> tuple[dict, dict, np.ndarray, np.ndarray]:
    """(reference tracks, other tracks, rotation world_from_B, translation)."""
    rng = np.random.default_rng(seed)
    times = np.arange(round(DURATION_S / FRAME_S)) * FRAME_S
    centre = rng.uniform(-0.5, 0.5, (DRONES, 1, 3))
    freq, phase = rng.uniform(0.1, 0.4, (DRONES, 2, 1, 3)), rng.uniform(0, 2 * np.pi, (DRONES, 2, 1, 3))
    amplitude = rng.uniform(0.1, 0.25, (DRONES, 2, 1, 3))
    paths = centre + (amplitude * np.sin(2 * np.pi * freq * times[None, None, :, None] + phase)).sum(axis=1)
    rotation = Rotation.random(random_state=seed).as_matrix()
    translation = rng.uniform(-3.0, 3.0, 3)
    reference, other = {}, {}
    for drone in range(DRONES):
        if drone != DRONES - 1:  # the last one only B sees
            reference[100 + drone] = TrackSeries(times, paths[drone] + rng.normal(0, NOISE_M, paths[drone].shape))
        if drone != 0:  # the first one only A sees
            kept = rng.random(len(times)) >= 0.05
            kept[[0, -1]] = True
            in_b = (paths[drone] - translation) @ rotation + rng.normal(0, NOISE_M, paths[drone].shape)
            other[200 + drone] = TrackSeries(times[kept] + offset_s, in_b[kept])
    return reference, other, rotation, translation


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0))))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--offsets-ms", type=float, nargs="+", default=[0.0, 40.0, 120.0, 300.0])
    args = p.parse_args(argv)
    print(f"# bench_registration: {platform.machine()}, Python {platform.python_version()}; "
          f"{DRONES} drones, {DURATION_S:.0f} s at {1 / FRAME_S:.0f} Hz, {NOISE_M * 100:.0f} cm noise")
    print(f"{'seed':>4} {'offset ms':>9} | {'estimated: found ms':>19} {'residual cm':>11} {'rot deg':>7} {'trans cm':>8}"
          f" | {'shared clock: residual cm':>25} {'rot deg':>7} {'trans cm':>8}")
    for offset_ms in args.offsets_ms:
        for seed in args.seeds:
            reference, other, rotation, translation = scene(seed, offset_ms / 1e3)
            cells = []
            for settings in (RegistrationSettings(), RegistrationSettings(estimate_clock_offset=False)):
                try:
                    fit = register(reference, other, settings)
                except ValueError as exc:
                    cells.append(f"failed: {exc}"[:60])
                    continue
                found = "-" if fit.clock_offset_s is None else f"{fit.clock_offset_s * 1e3:+.1f}"
                cells.append((found, fit.rms_residual_m * 100, angle_deg(fit.rotation, rotation),
                              np.linalg.norm(fit.translation - translation) * 100))
            estimated, shared = cells
            left = (f"{estimated[0]:>19} {estimated[1]:11.2f} {estimated[2]:7.3f} {estimated[3]:8.2f}"
                    if isinstance(estimated, tuple) else f"{estimated:>49}")
            right = (f"{shared[1]:25.2f} {shared[2]:7.3f} {shared[3]:8.2f}" if isinstance(shared, tuple)
                     else shared)
            print(f"{seed:>4} {offset_ms:9.0f} | {left} | {right}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

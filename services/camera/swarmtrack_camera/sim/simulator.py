"""The simulated stereo rig: swarm motion, rendering and ground truth, one frame per step()."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from swarmtrack_shared.rig import StereoRig

from .background import render_backgrounds
from .drone_model import ARM, BODY, LEG, MOTOR, N_MATERIALS, build_quadcopter
from .motion import AttitudeFilter, initial_yaw, make_motion
from .render import DroneRenderer, NoisePool
from .scenario import Scenario


@dataclass(frozen=True)
class SimFrame:
    """One rendered stereo pair and its ground truth (world metres, pixels in the rig's convention)."""

    seq: int
    t: float  # seconds, seq / fps
    left: np.ndarray  # (H, W, 3) uint8 BGR
    right: np.ndarray  # (H, W, 3) uint8 BGR
    ids: np.ndarray  # (N,) int64, 1..N, stable over the run
    positions_world: np.ndarray  # (N, 3) drone body centres
    velocities_world: np.ndarray  # (N, 3)
    boxes_left: np.ndarray  # (N, 4) xyxy of the projected silhouette, clipped; NaN rows when out of view
    boxes_right: np.ndarray  # (N, 4)
    visible_left: np.ndarray  # (N,) fraction of the silhouette hidden neither by nearer drones nor the border
    visible_right: np.ndarray  # (N,)


class Simulator:
    """Deterministic for ``scenario.seed``: the same scenario and rig give identical frames.

    Independent random streams (spawned from the seed) drive motion, appearance, background and
    noise, so e.g. changing the noise level does not change the trajectories. Renders with ``rig``
    (normally ``scenario.build_rig()``), whose image size and intrinsics are authoritative.
    """

    def __init__(self, scenario: Scenario, rig: StereoRig):
        if not isinstance(scenario, Scenario):
            raise TypeError("scenario must be a Scenario (see load_scenario)")
        if not isinstance(rig, StereoRig):
            raise TypeError("rig must be a swarmtrack_shared.rig.StereoRig")
        self.scenario = scenario
        self.rig = rig
        self.dt = 1.0 / scenario.fps
        n = scenario.n_drones
        motion_seed, look_seed, background_seed, noise_seed = np.random.SeedSequence(scenario.seed).spawn(4)
        motion_rng = np.random.default_rng(motion_seed)
        look_rng = np.random.default_rng(look_seed)
        self._noise_rng = np.random.default_rng(noise_seed)

        randomisation = scenario.randomisation
        gain = float(look_rng.uniform(*randomisation.lighting_gain))
        self.blur_sigma_px = float(look_rng.uniform(*randomisation.blur_sigma_px))
        jitter = randomisation.drone_size_jitter
        scales_m = scenario.drone.size_m * look_rng.uniform(1.0 - jitter, 1.0 + jitter, n)
        material_bgr, rotor_bgr = self._drone_colours(look_rng)

        bound_half_m = scenario.volume.half_m - scenario.max_drone_radius_m
        self._motion = make_motion(scenario, bound_half_m, motion_rng)
        yaw = initial_yaw(scenario, self._motion.velocities, motion_rng)
        self._attitude = AttitudeFilter(scenario.motion, self._motion.velocities, yaw)

        self._backgrounds = render_backgrounds(scenario.background, rig, np.asarray(scenario.volume.centre, float),
                                               np.random.default_rng(background_seed), gain)
        self._renderer = DroneRenderer(rig, build_quadcopter(legs=scenario.drone.legs), scales_m, material_bgr,
                                       rotor_bgr, scenario.drone.rotor_opacity, gain)
        shape = (rig.height, rig.width, 3)
        self._noise = NoisePool(shape, scenario.noise.sigma, self._noise_rng) if scenario.noise.sigma > 0 else None
        self._ids = np.arange(1, n + 1, dtype=np.int64)
        self.seq = 0

    @property
    def backgrounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The static (left, right) scene behind the drones, (H, W, 3) uint8; treat as read-only."""
        return self._backgrounds

    def _drone_colours(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(N, N_MATERIALS, 3) and (N, 3): the scenario's colours, shifted per drone by the jitter."""
        drone, n = self.scenario.drone, self.scenario.n_drones
        materials = np.zeros((N_MATERIALS, 3))
        materials[BODY], materials[ARM] = drone.body_bgr, drone.arm_bgr
        materials[MOTOR], materials[LEG] = drone.motor_bgr, drone.leg_bgr
        spread = self.scenario.randomisation.drone_colour_jitter
        # Mostly a brightness shift, with a smaller tint so drones differ in hue as well.
        shift = rng.uniform(-spread, spread, (n, 1, 1)) + rng.uniform(-spread / 4, spread / 4, (n, 1, 3))
        material_bgr = np.clip(materials[None] + shift, 0, 255)
        rotor_bgr = np.clip(np.asarray(drone.rotor_bgr, float)[None] + shift[:, 0], 0, 255)
        return material_bgr, rotor_bgr

    def step(self) -> SimFrame:
        """Render the current state as frame ``seq`` (t = seq / fps), then advance by 1 / fps."""
        motion = self._motion
        left, right = self._backgrounds[0].copy(), self._backgrounds[1].copy()
        (boxes_left, visible_left), (boxes_right, visible_right) = self._renderer.render(
            (left, right), motion.positions, self._attitude.rotations())
        for image in (left, right):
            if self.blur_sigma_px > 0:
                cv2.GaussianBlur(image, (0, 0), self.blur_sigma_px, dst=image)
            if self._noise is not None:
                self._noise.add_to(image, self._noise_rng)
        frame = SimFrame(
            seq=self.seq,
            t=self.seq / self.scenario.fps,
            left=left,
            right=right,
            ids=self._ids.copy(),
            positions_world=motion.positions.copy(),
            velocities_world=motion.velocities.copy(),
            boxes_left=boxes_left,
            boxes_right=boxes_right,
            visible_left=visible_left,
            visible_right=visible_right,
        )
        self.skip()
        return frame

    def skip(self) -> None:
        """Advance by 1 / fps without rendering (frame ``seq`` is never drawn): a rig that fell
        behind its frame clock catches up. Motion stays the same; noise, drawn per rendered
        frame, then differs from a run that rendered every frame."""
        self._motion.step(self.dt)
        self._attitude.update(self._motion.velocities, self._motion.accelerations, self.dt)
        self.seq += 1

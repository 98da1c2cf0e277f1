"""Scenario files: everything that defines one simulated stereo recording.

A scenario is a YAML mapping validated by :class:`Scenario` (unknown keys are errors). Every section
has defaults that reproduce the paper's set-up (a 2 m cube centred at the world origin, 30 cm
quadcopters, a stereo rig 3 m from the cube centre, 800x800 images at 25 fps), so a file only states
what differs. Units are in the field names (``_m`` metres, ``_s`` seconds, ``_deg`` degrees,
``_mps`` m/s, ``_mps2`` m/s^2, ``_bgr`` OpenCV colour triples 0-255).

Sections
--------
- ``volume``: the cube the swarm flies in (``size_m`` edge, ``centre`` in world metres, Z up).
- ``drone``: the quadcopter's ``size_m`` (rotor tip to tip) and part colours.
- ``motion``: one of ``flocking`` (boids), ``crisscross`` (straight paths through the centre),
  ``random_waypoints`` or ``static`` (hovering, optionally at scripted ``positions_m``); the
  ``type`` key selects it.
- ``camera``: where the rig stands (``distance_m``/``azimuth_deg``/``elevation_deg`` around the
  volume centre, see ``StereoRig.looking_at``) and its intrinsics.
- ``rigs``: several rigs watching the same swarm (optional): each a ``rig_id`` and where it stands
  (``distance_m``/``azimuth_deg``/``elevation_deg``, unset: ``camera``'s), all with ``camera``'s
  intrinsics. Every rig renders the same truth; ``for_rig(rig_id)`` is the one-rig scenario a
  camera service runs.
- ``background``: ``sky`` (gradient), ``clouds`` (gradient and soft clouds, the default),
  ``ground`` (clouds above a textured ground plane) or ``buildings`` (ground and a skyline).
- ``noise``: per-frame Gaussian sensor noise in grey levels.
- ``randomisation``: per-run ranges a dataset generator widens (lighting gain, blur, drone size and
  colour spread); the defaults change nothing.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.schemas import Id

Vec3 = tuple[float, float, float]
Channel = Annotated[int, Field(ge=0, le=255)]
ColourBGR = tuple[Channel, Channel, Channel]


class ScenarioError(ValueError):
    """A scenario file that cannot be read or does not validate; the message names the fields."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _ordered_range(value: tuple[float, float]) -> tuple[float, float]:
    if value[0] > value[1]:
        raise ValueError(f"range must be (low, high) with low <= high, got {value}")
    return value


class VolumeConfig(_Section):
    """The cube the drones fly in."""

    size_m: float = Field(2.0, gt=0, le=1000)
    centre: Vec3 = (0.0, 0.0, 0.0)

    @property
    def half_m(self) -> float:
        return self.size_m / 2.0


class DroneConfig(_Section):
    """Quadcopter appearance. Colours are the unlit material; faces are shaded by a fixed sun."""

    size_m: float = Field(0.3, gt=0.01, le=10, description="rotor tip to rotor tip")
    body_bgr: ColourBGR = (52, 48, 46)
    arm_bgr: ColourBGR = (34, 34, 36)
    motor_bgr: ColourBGR = (62, 60, 58)
    leg_bgr: ColourBGR = (40, 40, 40)
    rotor_bgr: ColourBGR = (95, 95, 98)
    # Spinning rotors show as translucent discs. Discs below 0.25 opacity do not count as silhouette.
    rotor_opacity: float = Field(0.55, ge=0.0, le=1.0)
    legs: bool = True


class _MotionBase(_Section):
    speed_mps: float = Field(0.6, gt=0, le=50, description="typical (flocking: initial) speed")
    min_start_separation_m: float = Field(0.35, ge=0, le=100)
    # Attitude: yaw turns toward the horizontal heading; the body tilts toward the low-passed
    # acceleration like a real multirotor (thrust = m (a + g)).
    yaw_rate_dps: float = Field(90.0, ge=0, le=3600)
    tilt_time_constant_s: float = Field(0.15, gt=0, le=10)
    max_tilt_deg: float = Field(35.0, ge=0, le=80)


class FlockingMotionConfig(_MotionBase):
    """Boids: separation, alignment and cohesion among neighbours, soft walls, random wander."""

    type: Literal["flocking"] = "flocking"
    min_speed_mps: float = Field(0.3, ge=0, le=50)
    max_speed_mps: float = Field(1.0, gt=0, le=50)
    max_accel_mps2: float = Field(3.0, gt=0, le=100)
    neighbour_radius_m: float = Field(0.8, gt=0, le=100)
    separation_radius_m: float = Field(0.55, gt=0, le=100)
    separation_accel_mps2: float = Field(3.0, ge=0, le=100)
    alignment_gain_per_s: float = Field(0.8, ge=0, le=100)
    cohesion_gain_per_s2: float = Field(0.4, ge=0, le=100)
    wall_margin_m: float = Field(0.3, ge=0, le=100, description="soft-wall band inside the volume")
    wall_stiffness_per_s2: float = Field(8.0, ge=0, le=1000)
    wander_accel_mps2: float = Field(0.5, ge=0, le=100)
    wander_time_s: float = Field(1.0, gt=0, le=100)

    @model_validator(mode="after")
    def _speeds_ordered(self) -> FlockingMotionConfig:
        if not self.min_speed_mps <= self.speed_mps <= self.max_speed_mps:
            raise ValueError("need min_speed_mps <= speed_mps <= max_speed_mps")
        return self


class CrisscrossMotionConfig(_MotionBase):
    """Each drone shuttles along its own straight line through the centre region (the hard case).

    Positions follow ``offset + direction * L sin(w t + phase)``; all drones share ``w`` so the
    pattern is periodic, and lines/phases are drawn so that drones keep ``min_start_separation_m``
    over the whole period where the sampler can find such a layout (see motion.py).
    """

    type: Literal["crisscross"] = "crisscross"
    speed_jitter: float = Field(0.2, ge=0, lt=1, description="relative spread of peak speeds")
    crossing_radius_m: float = Field(0.5, ge=0, le=100, description="lines pass this close to centre")
    max_elevation_deg: float = Field(30.0, ge=0, le=90, description="steepest path")
    end_margin_m: float = Field(0.1, ge=0, le=100, description="turn-around points inside the walls")


class RandomWaypointsMotionConfig(_MotionBase):
    """Each drone flies to a random waypoint, slows on arrival and picks the next one."""

    type: Literal["random_waypoints"] = "random_waypoints"
    speed_jitter: float = Field(0.3, ge=0, lt=1)
    max_speed_mps: float = Field(1.0, gt=0, le=50)
    max_accel_mps2: float = Field(3.0, gt=0, le=100)
    steer_gain_per_s: float = Field(2.0, gt=0, le=100)
    arrival_radius_m: float = Field(0.15, gt=0, le=100)
    separation_radius_m: float = Field(0.55, gt=0, le=100)
    separation_accel_mps2: float = Field(3.0, ge=0, le=100)
    wall_margin_m: float = Field(0.2, ge=0, le=100, description="soft-wall band; waypoints stay inside it")
    wall_stiffness_per_s2: float = Field(8.0, ge=0, le=1000)


class StaticMotionConfig(_MotionBase):
    """Hovering drones; ``positions_m``/``yaw_deg`` script them (tests, occlusion studies)."""

    type: Literal["static"] = "static"
    positions_m: list[Vec3] | None = None
    yaw_deg: list[float] | None = None


MotionConfig = Annotated[
    FlockingMotionConfig | CrisscrossMotionConfig | RandomWaypointsMotionConfig | StaticMotionConfig,
    Field(discriminator="type"),
]


class CameraConfig(_Section):
    """Rig placement around the volume centre and the shared intrinsics of both views."""

    distance_m: float = Field(3.0, gt=0, le=10000)
    azimuth_deg: float = Field(0.0, ge=-360, le=360)
    elevation_deg: float = Field(0.0, ge=-90, le=90)
    width: int = Field(800, ge=16, le=8192)
    height: int = Field(800, ge=16, le=8192)
    fx: float = Field(600.0, gt=0)
    fy: float = Field(600.0, gt=0)
    cx: float | None = Field(None, description="default: width / 2")
    cy: float | None = Field(None, description="default: height / 2")
    baseline_m: float = Field(0.12, gt=0, le=100)


class RigPlacement(_Section):
    """One rig of a multi-rig scenario: its id and where it stands (unset: the ``camera`` section's)."""

    rig_id: Id
    distance_m: float | None = Field(None, gt=0, le=10000)
    azimuth_deg: float | None = Field(None, ge=-360, le=360)
    elevation_deg: float | None = Field(None, ge=-90, le=90)


class BackgroundConfig(_Section):
    """The static scene behind the drones, rendered once per view (exact stereo for finite depth)."""

    type: Literal["sky", "clouds", "ground", "buildings"] = "clouds"
    sky_zenith_bgr: ColourBGR = (205, 160, 110)
    sky_horizon_bgr: ColourBGR = (238, 226, 214)
    cloud_bgr: ColourBGR = (246, 246, 246)
    cloud_cover: float = Field(0.45, ge=0, le=1, description="fraction of the sky under cloud")
    ground_z_m: float = Field(-2.0, description="world height of the ground plane")
    ground_bgr: ColourBGR = (72, 112, 98)
    n_buildings: int = Field(40, ge=0, le=500)
    building_distance_m: tuple[float, float] = Field((45.0, 160.0), description="from the volume centre")

    _building_distance_ordered = field_validator("building_distance_m")(_ordered_range)

    @property
    def has_ground(self) -> bool:
        return self.type in ("ground", "buildings")


class NoiseConfig(_Section):
    sigma: float = Field(2.0, ge=0, le=60, description="Gaussian sensor noise, grey levels")


class RandomisationConfig(_Section):
    """Per-run variation, drawn once per Simulator from the scenario seed (defaults: none)."""

    lighting_gain: tuple[float, float] = Field((1.0, 1.0), description="image brightness factor range")
    blur_sigma_px: tuple[float, float] = Field((0.0, 0.0), description="Gaussian optics blur range")
    drone_size_jitter: float = Field(0.0, ge=0, lt=0.5, description="size x U(1-j, 1+j) per drone")
    drone_colour_jitter: float = Field(0.0, ge=0, le=100, description="grey levels, per drone")

    _ranges_ordered = field_validator("lighting_gain", "blur_sigma_px")(_ordered_range)

    @field_validator("lighting_gain")
    @classmethod
    def _gain_positive(cls, value: tuple[float, float]) -> tuple[float, float]:
        if value[0] <= 0 or value[1] > 8:
            raise ValueError("lighting gain must lie in (0, 8]")
        return value

    @field_validator("blur_sigma_px")
    @classmethod
    def _blur_bounded(cls, value: tuple[float, float]) -> tuple[float, float]:
        if value[0] < 0 or value[1] > 20:
            raise ValueError("blur sigma must lie in [0, 20] px")
        return value


class Scenario(_Section):
    """One simulated run. ``build_rig()`` gives the matching StereoRig."""

    name: str = Field("default", pattern=r"^[A-Za-z0-9_.-]{1,64}$")
    seed: int = Field(0, ge=0)
    rig_id: Id = "rig0"
    n_drones: int = Field(10, ge=1, le=250)
    fps: float = Field(25.0, gt=0, le=1000)
    duration_s: float = Field(60.0, gt=0)
    volume: VolumeConfig = VolumeConfig()
    drone: DroneConfig = DroneConfig()
    motion: MotionConfig = FlockingMotionConfig()
    camera: CameraConfig = CameraConfig()
    rigs: list[RigPlacement] | None = Field(None, min_length=1, description="several rigs on one swarm")
    background: BackgroundConfig = BackgroundConfig()
    noise: NoiseConfig = NoiseConfig()
    randomisation: RandomisationConfig = RandomisationConfig()

    @property
    def n_frames(self) -> int:
        """Frames in ``duration_s``; the Simulator itself runs for as long as it is stepped."""
        return max(1, round(self.duration_s * self.fps))

    @property
    def max_drone_radius_m(self) -> float:
        return self.drone.size_m * (1.0 + self.randomisation.drone_size_jitter) / 2.0

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        half = self.volume.half_m
        radius = self.max_drone_radius_m
        if radius >= half:
            raise ValueError(f"drone.size_m ({self.drone.size_m}) does not fit in volume.size_m ({self.volume.size_m})")
        # Both cameras must see every point of the volume in front of them: the volume's
        # circumscribed sphere (plus a drone) has to lie beyond the camera plane.
        needed = half * math.sqrt(3.0) + radius
        if self.camera.distance_m <= needed:
            raise ValueError(f"camera.distance_m ({self.camera.distance_m}) must exceed {needed:.3f} m "
                             "(the volume's half-diagonal plus a drone radius)")
        cam = self.camera
        if cam.cx is not None and not 0 <= cam.cx <= cam.width:
            raise ValueError("camera.cx must lie inside the image")
        if cam.cy is not None and not 0 <= cam.cy <= cam.height:
            raise ValueError("camera.cy must lie inside the image")
        if self.background.has_ground:
            floor = self.volume.centre[2] - half
            if self.background.ground_z_m >= floor:
                raise ValueError(f"background.ground_z_m ({self.background.ground_z_m}) must lie below the "
                                 f"volume floor ({floor})")
            camera_z = self.volume.centre[2] + cam.distance_m * math.sin(math.radians(cam.elevation_deg))
            if camera_z <= self.background.ground_z_m + 0.05:
                raise ValueError("camera.elevation_deg puts the rig below background.ground_z_m")
        motion = self.motion
        if isinstance(motion, StaticMotionConfig):
            for field in ("positions_m", "yaw_deg"):
                values = getattr(motion, field)
                if values is not None and len(values) != self.n_drones:
                    raise ValueError(f"motion.{field} has {len(values)} entries, n_drones is {self.n_drones}")
            for index, position in enumerate(motion.positions_m or ()):
                if max(abs(p - c) for p, c in zip(position, self.volume.centre)) > half - radius:
                    raise ValueError(f"motion.positions_m[{index}] {position} puts the drone outside the volume")
        # Random sequential placement jams near 38 % packing; refuse clearly hopeless requests early.
        inner = max(0.0, 2.0 * (half - radius))
        ball = math.pi / 6.0 * motion.min_start_separation_m**3
        if self.n_drones * ball > 0.3 * inner**3 and not (
            isinstance(motion, StaticMotionConfig) and motion.positions_m is not None
        ):
            raise ValueError(f"n_drones ({self.n_drones}) cannot start motion.min_start_separation_m "
                             f"({motion.min_start_separation_m}) apart inside volume.size_m ({self.volume.size_m})")
        return self

    @model_validator(mode="after")
    def _rigs_each_valid(self) -> Scenario:
        if self.rigs is None:
            return self
        ids = [placement.rig_id for placement in self.rigs]
        if len(set(ids)) != len(ids):
            raise ValueError(f"rigs: rig ids must be unique, got {ids}")
        for index, placement in enumerate(self.rigs):
            try:
                self.for_rig(placement.rig_id)
            except ValidationError as exc:  # the one-rig checks (distance, ground), named by rig
                raise ValueError(f"rigs[{index}] ({placement.rig_id}): {format_validation_error(exc).strip()}") from None
        return self

    @property
    def rig_ids(self) -> list[str]:
        """Every rig's id: the ``rigs`` list's, or the one ``rig_id``."""
        return [self.rig_id] if self.rigs is None else [placement.rig_id for placement in self.rigs]

    def for_rig(self, rig_id: str | None = None) -> Scenario:
        """The one-rig scenario of rig ``rig_id`` (None: the first): same swarm, same seed, so the
        same truth, seen from that rig's place."""
        if self.rigs is None:
            if rig_id not in (None, self.rig_id):
                raise ValueError(f"scenario {self.name} has one rig, {self.rig_id}, not {rig_id}")
            return self
        placement = self.rigs[0] if rig_id is None else next(
            (p for p in self.rigs if p.rig_id == rig_id), None)
        if placement is None:
            raise ValueError(f"scenario {self.name} has no rig {rig_id} (its rigs: {', '.join(self.rig_ids)})")
        where = placement.model_dump(exclude={"rig_id"}, exclude_none=True)
        return Scenario.model_validate({**self.model_dump(exclude={"rigs"}), "rig_id": placement.rig_id,
                                        "camera": {**self.camera.model_dump(), **where}})

    def build_rigs(self) -> list[StereoRig]:
        """Every rig's StereoRig, in the ``rigs`` order."""
        return [self.for_rig(rig_id).build_rig() for rig_id in self.rig_ids]

    def build_rig(self) -> StereoRig:
        """The first rig's StereoRig (the only one, without ``rigs``)."""
        if self.rigs is not None:
            return self.for_rig().build_rig()
        cam = self.camera
        return StereoRig.looking_at(
            distance_m=cam.distance_m,
            azimuth_deg=cam.azimuth_deg,
            elevation_deg=cam.elevation_deg,
            target=self.volume.centre,
            rig_id=self.rig_id,
            width=cam.width,
            height=cam.height,
            fx=cam.fx,
            fy=cam.fy,
            cx=cam.cx if cam.cx is not None else cam.width / 2.0,
            cy=cam.cy if cam.cy is not None else cam.height / 2.0,
            baseline_m=cam.baseline_m,
        )


def format_validation_error(error: ValidationError) -> str:
    """One line per problem, each starting with the dotted field path (``motion.flocking.fps``)."""
    lines = []
    for item in error.errors():
        where = ".".join(str(part) for part in item["loc"]) or "(scenario)"
        lines.append(f"  {where}: {item['msg']}")
    return "\n".join(lines)


BUNDLED_SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def resolve_scenario(name_or_path: str | Path) -> Path:
    """A scenario file from a path, or from the name of a bundled scenario (``paper_10``)."""
    path = Path(name_or_path)
    if path.exists():
        return path
    bundled = BUNDLED_SCENARIOS / f"{name_or_path}.yaml"
    if path.suffix == "" and bundled.exists():
        return bundled
    names = ", ".join(sorted(p.stem for p in BUNDLED_SCENARIOS.glob("*.yaml")))
    raise ScenarioError(f"scenario {str(name_or_path)!r} is neither a file nor a bundled scenario ({names})")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario (a YAML path or a bundled name); errors name the offending fields."""
    path = resolve_scenario(path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: a scenario must be a YAML mapping, got {type(data).__name__}")
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(f"{path}: invalid scenario:\n{format_validation_error(exc)}") from exc

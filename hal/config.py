"""Config models that backends need to see: the robot's geometry and the simulated world.

They live in ``hal`` (the contract) rather than in ``idrive`` because both the daemon and the
backends read them, and imports only point into ``hal``. Defaults are the paper's robot
(``shared/reference/paper-figures.md``); ``docs/model.md`` gives every parameter's provenance
(paper, derived, calibrated to one of the paper's figures, or assumed) and the equations.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

# The physical limits the ranges below come from (shared/reference/protocols.md, paper-figures.md).
MOTOR_MAX_A = 20.0  # Roboteq SDC2130: 20 A per channel
ACTUATOR_MAX_A = 10.0  # LINAK LA25 at 24 V draws a few amps at full load; 10 A is a shorted motor
STROKE_MAX_MM = 300.0  # the LA25 comes in strokes of 20-200 mm: room for a longer custom one, not a typo
GRID_MAX_M = 100_000.0  # a total station measures a few km; the local grid stays inside +-100 km


class Strict(BaseModel):
    """Unknown keys are errors: a typo in a config must not silently fall back to a default.

    ``strict``: a value of the wrong type is an error, not coerced (``"60"`` is not a number, ``1`` is
    not ``true``; an integer is still a valid float). ``allow_inf_nan=False``: NaN and infinity are
    never a length, a rate or a timeout, and would pass every ``ge``/``le`` bound unnoticed (a NaN
    compares false with everything).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class PrismMount(Strict):
    """Where the prism sits on the frame, relative to the reference point (x forward, y left, z up).

    Source of the default (-0.10, -0.20, 0.80): assumed. The paper says only that the prism "was attached
    at the highest part of the robot" (its fig. 4 shows a mast); where on the frame is not given. The
    turn footprint (``idrive paper``) is the prism's track, so it is a prediction that rests on this
    assumption: measure the mount on yours and set it here (``docs/model.md`` §6).
    """

    x_m: float = Field(-0.10, ge=-3, le=3, description="on the 2 m frame, or a mast on it")
    y_m: float = Field(-0.20, ge=-3, le=3)
    z_m: float = Field(0.80, ge=-1, le=5)

    def offset_world(self, yaw: float, pitch: float, roll: float) -> tuple[float, float, float]:
        """The mount vector in the local grid, R_z(yaw) R_y(pitch) R_x(roll) (radians): the lever arm
        both the simulator (where the prism is) and the fusion (where the robot is) need."""
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        y1 = cr * self.y_m - sr * self.z_m
        z1 = sr * self.y_m + cr * self.z_m
        x2 = cp * self.x_m + sp * z1
        z2 = -sp * self.x_m + cp * z1
        cy, sy = math.cos(yaw), math.sin(yaw)
        return cy * x2 - sy * y1, sy * x2 + cy * y1, z2


class ActuatorPositions(Strict):
    """Actuator extension (mm) for each spike mode and tool position."""

    retracted_mm: float = Field(0.0, ge=0, le=STROKE_MAX_MM, description="LA25 strokes are 20-200 mm")
    passive_mm: float = Field(50.0, ge=0, le=STROKE_MAX_MM)
    active_mm: float = Field(100.0, ge=0, le=STROKE_MAX_MM)
    tool_raised_mm: float = Field(0.0, ge=0, le=STROKE_MAX_MM)
    tool_lowered_mm: float = Field(100.0, ge=0, le=STROKE_MAX_MM)
    tolerance_mm: float = Field(2.0, gt=0, le=20, description="closer than this counts as reached")

    @model_validator(mode="after")
    def _ordered(self) -> ActuatorPositions:
        if not self.retracted_mm < self.passive_mm < self.active_mm:
            raise ValueError("spike positions must satisfy retracted_mm < passive_mm < active_mm")
        gaps = (self.passive_mm - self.retracted_mm, self.active_mm - self.passive_mm,
                abs(self.tool_lowered_mm - self.tool_raised_mm))
        if min(gaps) <= 2 * self.tolerance_mm:
            raise ValueError("positions closer than 2 x tolerance_mm cannot be told apart "
                             "(retracted/passive/active, tool_raised/tool_lowered)")
        return self


class DriveConfig(Strict):
    """The slide drive: DC motor, gearbox, chain sprocket, slide guides (``docs/model.md`` §1).

    The daemon converts motor amps to the chain's force with these (``force_per_amp_n``), so
    ``idrive calibrate`` can tell draft and castor resistance from the currents of straight runs;
    the simulator runs the motor on them. Defaults: an assumed 120 W 24 V permanent-magnet motor of
    the BCI-63.55's size (no datasheet figures at hand), geared so the full-command slide speed is
    the simulator's; the no-load current is calibrated so the paper's 1.5 A return comes out.
    """

    torque_constant_nm_per_a: float = Field(0.06, gt=0, description="k_t = k_e (V s/rad) of the motor")
    resistance_ohm: float = Field(0.5, ge=0, description="armature resistance incl. brushes and wiring")
    # FITTED to the paper's 1.5 A returning the slide (I_0 + rail_n / K = 1.50 A)
    no_load_a: float = Field(1.28, ge=0, description="motor + gearbox current at stroke speed with no load")
    gear_ratio: float = Field(175.0, gt=0, description="motor turns per sprocket turn")
    sprocket_radius_m: float = Field(0.025, gt=0, description="pitch radius of the chain sprocket")
    efficiency: float = Field(0.6, gt=0, le=1, description="gearbox x chain")
    rail_n: float = Field(55.0, ge=0, description="slide on its guides, spikes out: the return stroke's load")
    # FITTED together to the paper's "always around 2 A" turning (the torsion factor 2 mu s / b = 1.0)
    guide_friction: float = Field(0.2, ge=0, description="slide guide friction against a twisting load")
    guide_base_m: float = Field(0.10, gt=0, description="distance between the slide's guide rollers")

    @property
    def force_per_amp_n(self) -> float:
        """Chain force per motor amp above the no-load current: G eta k_t / r."""
        return self.gear_ratio * self.efficiency * self.torque_constant_nm_per_a / self.sprocket_radius_m

    def torsion(self, spike_lateral_m: float) -> float:
        """Extra guide friction per newton pulled when one spike holds: the pull is offset by s from the
        chain, the guides carry the couple F s / b, and each guide's friction is mu times its share."""
        return 2.0 * self.guide_friction * spike_lateral_m / self.guide_base_m


class CastorConfig(Strict):
    """The frame's castor wheels (``docs/model.md`` §4): how they resist rolling, rotating and swivelling."""

    trail_m: float = Field(0.06, gt=0, description="castor trail: swivel axis ahead of the wheel's contact")
    reach_m: float = Field(0.35, gt=0, description="distance from an anchored spike to the nearest castors")
    crosswise_gain: float = Field(0.7, gt=0, le=1, description="turn / model turn while the castors stand crosswise")
    gyration_m: float = Field(0.8, ge=0, description="radius of gyration of the castor loads about A")
    realign_m: float = Field(0.5, gt=0, description="straight travel that swings them back in line (1/e)")

    @property
    def swivel_deg(self) -> float:
        """Frame rotation that swivels the castors (1/e): a trailing castor turns into its path within
        about one trail of travel at its contact, and the nearest castors travel reach x angle."""
        return math.degrees(self.trail_m / self.reach_m)


class RobotGeometry(Strict):
    """The push-pull frame, the turning model of equations (1) and (2), and the drive.

    x1/x2: distance along the axis from the frame's centre of resistance A to the spikes' mounts with
    the slide at the front / back (x1 - x2 is the stroke). The active spike leans back so that it
    digs in under a backward load; its tip, which is what pivots in the soil, trails the mount by
    ``spike_trail_m``. y1/y2: the forward shift of A by dynamic weight transfer during expansion, at
    full expansion / full contraction (paper: x3 = x1 - y1, x4 = x2 - y2); z1/z2: its sideways shift
    then, in the body frame (positive to the left: s3 = s - z for the left spike, s + z for the
    right one). Shifts are calibrated (``idrive calibrate``); see ``docs/model.md`` §3.
    """

    length_m: float = Field(2.0, gt=0, le=10, description="frame length")
    width_m: float = Field(0.55, gt=0, le=5, description="frame width (the spikes must fit inside it)")
    stroke_m: float = Field(1.12, gt=0, le=5, description="slide travel, back end to front end")
    mass_kg: float = Field(90.0, gt=0, le=2000)
    # s, x1, x2 and the shifts y1 = y2 = 0.15: set to the paper's own uncalibrated model figures (alpha = 21°,
    # beta = 32°; paper-figures.md), not to a measurement
    spike_lateral_m: float = Field(0.25, gt=0, le=2.5, description="s: lateral offset of each spike from the axis")
    # FITTED to the paper's 60° per turning cycle on concrete (3 cycles for 180°); the paper's own geometry
    # without it (0) turns 146° in 3 cycles (seed 1)
    spike_trail_m: float = Field(0.065, ge=0, le=1, description="the active spike's tip behind its mount")
    spike_depth_m: float = Field(0.08, gt=0, le=1, description="depth an active spike is pushed to")
    spike_max_depth_m: float = Field(0.15, gt=0, le=1, description="deepest a dragged spike can dig")
    spike_dig_rate: float = Field(0.15, ge=0, le=10, description="depth a dragged spike gains per metre (its rake)")
    resistance_x_m: float = Field(-0.60, ge=-10, le=10, description="A: body x of the frame's centre of resistance")
    x1_m: float = Field(1.55, gt=0, le=10, description="A to the spikes, slide at the front")
    x2_m: float = Field(0.43, gt=0, le=10, description="A to the spikes, slide at the back (x1_m - x2_m = stroke_m)")
    y1_m: float = Field(0.15, ge=-5, le=5, description="forward shift of A at full expansion (calibrated)")
    y2_m: float = Field(0.15, ge=-5, le=5, description="forward shift of A at full contraction (calibrated)")
    z1_m: float = Field(0.02, ge=-2.5, le=2.5, description="lateral shift of A towards the gripping spike, expansion")
    z2_m: float = Field(0.02, ge=-2.5, le=2.5, description="lateral shift of A, contraction")
    tool_depth_m: float = Field(0.05, gt=0, le=0.3, description="working depth of the lowered tool")
    tool_x_m: float = Field(-0.95, ge=-10, le=10, description="body x of the tool")
    counts_per_m: float = Field(20000.0, ge=10, le=1e7, description="chain encoder counts per metre of slide travel")
    prism: PrismMount = PrismMount()
    actuators: ActuatorPositions = ActuatorPositions()
    drive: DriveConfig = DriveConfig()
    castors: CastorConfig = CastorConfig()

    @model_validator(mode="after")
    def _consistent(self) -> RobotGeometry:
        if abs((self.x1_m - self.x2_m) - self.stroke_m) > 1e-3:
            raise ValueError(
                f"x1_m - x2_m must equal stroke_m ({self.x1_m} - {self.x2_m} != {self.stroke_m})"
            )
        if self.x2_m - self.spike_trail_m - self.y2_m <= 0 or self.x1_m - self.spike_trail_m - self.y1_m <= 0:
            raise ValueError("y1_m/y2_m must be smaller than x1_m/x2_m less spike_trail_m "
                             "(x3, x4 must stay positive)")
        if self.spike_lateral_m - max(abs(self.z1_m), abs(self.z2_m)) <= 0:
            raise ValueError("|z1_m|, |z2_m| must be smaller than spike_lateral_m (s3, s4 must stay positive)")
        if self.spike_max_depth_m < self.spike_depth_m:
            raise ValueError("spike_max_depth_m must not be less than spike_depth_m")
        if 2 * self.spike_lateral_m > self.width_m:
            raise ValueError("spikes stick out of the robot: 2 * spike_lateral_m > width_m")
        return self

    def spike_x(self, slide_m: float) -> float:
        """Body x of the spikes' mounts with the slide at ``slide_m`` (0 = back)."""
        return self.resistance_x_m + self.x2_m + slide_m

    def pivot_x(self, slide_m: float) -> float:
        """Body x of an active spike's tip (where it pivots) with the slide at ``slide_m``."""
        return self.spike_x(slide_m) - self.spike_trail_m

    @property
    def weight_n(self) -> float:
        return self.mass_kg * 9.80665


SOIL_PRESETS = ("concrete", "loam", "sand", "wet_clay", "soil")


class SoilConfig(Strict):
    """How the ground answers the robot: a named preset (``sim_backends.soil``), every value overridable.

    ``soil`` is the paper's compacted soil bin, the same as ``loam``. See ``docs/model.md`` §5.
    """

    preset: Literal["concrete", "loam", "sand", "wet_clay", "soil"] = "loam"
    rolling_resistance: float | None = Field(None, ge=0, le=1, description="castor rolling resistance coefficient")
    draft_n_per_cm: float | None = Field(None, ge=0, le=10_000, description="tool draft per cm of depth at zero speed")
    draft_speed_per_kmh: float | None = Field(None, ge=0, le=10, description="relative draft increase per km/h")
    holding_n: float | None = Field(None, gt=0, le=1e6, description="what an active spike holds at its set depth")
    depth_exponent: float | None = Field(None, ge=0, le=3, description="holding ~ depth ** this (0: friction)")
    sensitivity: float | None = Field(None, ge=1, le=100, description="peak / remoulded strength (1: none)")
    remould_m: float | None = Field(None, gt=0, le=100,
        description="spike travel through the soil that remoulds it (1/e)")
    creep_per_m: float | None = Field(None, ge=0, le=10,
        description="creep of a held spike per metre pulled, at full load")
    creep_exponent: float | None = Field(None, ge=1, le=20, description="how steeply creep grows with the load ratio")
    penetration_n: float | None = Field(None, ge=0, le=1e5, description="LA25 force to push a spike to full depth")
    extraction_n: float | None = Field(None, ge=0, le=1e5, description="LA25 force to pull it out")
    press_n: float | None = Field(None, ge=0, le=1e5, description="weight a set spike takes off the castors")
    tool_penetration_n: float | None = Field(None, ge=0, le=1e5, description="LA25 force to push the tool in")
    hardness_gain: float | None = Field(None, ge=0, le=10, description="relative holding change per unit of hardness")
    hardness_wavelength_m: float | None = Field(None, gt=0, le=10_000, description="size of the patches of harder soil")
    holding_jitter: float | None = Field(None, ge=0, le=1, description="relative spread of holding per spike and set")
    slip_event_p: float | None = Field(None, ge=0, le=1, description="chance per grip that a stone or root gives way")
    slip_event_m: float | None = Field(None, gt=0.02, le=2, description="longest such slip")


class SimConfig(Strict):
    """The simulated world: deterministic for a seed, on the injected clock."""

    seed: int = Field(1, ge=0, lt=2**63)
    tick_s: float = Field(0.02, ge=0.001, le=0.1, description="physics and sensor scheduling step")
    soil: SoilConfig = SoilConfig()
    # FITTED (loosely) to the paper's "about 70 s per cycle": it comes out 74 s with the actuators' moves
    slide_speed_mps: float = Field(0.0415, gt=0, le=1,
        description="slide speed at full command (closed-loop speed mode)")
    slide_accel_mps2: float = Field(0.2, gt=0, le=10)
    actuator_speed_mmps: float = Field(12.5, gt=0, le=500, description="LA25 speed under load")
    imu_rate_hz: float = Field(50.0, gt=0, le=400)
    prism_rate_hz: float = Field(5.0, gt=0, le=20)
    slide_rate_hz: float = Field(20.0, gt=0, le=100)
    actuator_rate_hz: float = Field(10.0, gt=0, le=100)
    imu_yaw_noise_deg: float = Field(0.05, ge=0, le=10)
    imu_tilt_noise_deg: float = Field(0.05, ge=0, le=10)
    imu_gyro_bias_dps: float = Field(0.002, ge=0, le=1, description="yaw drift, deg/s (spread of the seeded bias)")
    imu_gyro_bias_fixed_dps: float | None = Field(None, ge=-1, le=1, description="the bias itself, deg/s, "
                                                  "instead of a seeded draw")
    imu_gyro_bias_walk_dps: float = Field(0.0, ge=0, le=0.1, description="bias random walk, deg/s per sqrt(s)")
    imu_gyro_noise_dps: float = Field(0.0, ge=0, le=10, description="white noise on the yaw rate, deg/s "
                                      "per sample (VN-100: 0.0035 deg/s/sqrt(Hz), 0.025 at 50 Hz)")
    prism_noise_m: float = Field(0.004, ge=0, le=1)
    prism_latency_s: float = Field(0.0, ge=0, le=1, description="an epoch reports where the prism was this "
                                   "long before it goes out")
    prism_dropout_s: float = Field(0.0, ge=0, le=3600, description="lost lock for this long ...")
    prism_dropout_every_s: float = Field(0.0, ge=0, le=86400,
                                         description="... once every this long (seeded phase); 0: never")
    prism_outlier_p: float = Field(0.0, ge=0, le=1, description="chance per epoch of an outlier fix")
    prism_outlier_m: float = Field(0.5, ge=0, le=100, description="how far off an outlier is (random direction)")
    current_noise_a: float = Field(0.05, ge=0, le=5)
    # Electrical model (docs/model.md): currents follow from the forces; these are what has no force.
    actuator_move_a: float = Field(0.45, ge=0, le=ACTUATOR_MAX_A, description="LA25 current moving with no load")
    actuator_n_per_a: float = Field(800.0, gt=0, le=1e5, description="LA25 force per amp above the no-load current")
    battery_ah: float = Field(17.0, gt=0, le=1000)
    battery_soc: float = Field(0.95, ge=0, le=1)
    battery_resistance_ohm: float = Field(0.1, ge=0, le=10, description="the pack's internal resistance and wiring")
    electronics_a: float = Field(0.8, ge=0, le=20, description="tablet, controller logic, sensors")
    current_limit_a: float = Field(8.0, gt=0, le=MOTOR_MAX_A,
                                   description="the Roboteq's amps limit (ALIM): motor amps against a jam")
    start_x_m: float = Field(0.0, ge=-GRID_MAX_M, le=GRID_MAX_M, description="local grid x (total station frame)")
    start_y_m: float = Field(0.0, ge=-GRID_MAX_M, le=GRID_MAX_M, description="local grid y")
    start_heading_deg: float = Field(0.0, ge=-360, le=360)
    start_slide_m: float | None = Field(None, ge=0, le=5, description="default: at the front")
    truth_rate_hz: float = Field(10.0, gt=0, le=400, description="/sim/truth rate when it is published")

    @model_validator(mode="after")
    def _dropouts(self) -> SimConfig:
        if self.prism_dropout_s > 0 and self.prism_dropout_every_s <= self.prism_dropout_s:
            raise ValueError(f"prism_dropout_every_s ({self.prism_dropout_every_s}) must be longer than "
                             f"prism_dropout_s ({self.prism_dropout_s})")
        return self

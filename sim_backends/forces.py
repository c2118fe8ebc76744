"""The forces on the robot and the currents that follow from them, as pure functions.

``docs/model.md`` writes these down with the provenance of every parameter. In short:

- the frame resists being moved by its castors' rolling resistance and the tool's draft; with one
  spike anchored it also rotates, and the castors' loads resist that about the centre of
  resistance A (virtual work over a slide increment);
- the chain pulls with the frame's resistance plus the slide's own friction on its guides, and,
  with one spike holding, the guides' friction against the twisting couple that pull makes;
- the motor's current is its no-load current plus the chain force's torque over k_t; the
  controller holds the commanded speed (closed-loop speed mode) with a duty of
  (k_e w + I R) / V, and the battery current is duty x motor current;
- an LA25's current is its no-load current plus the soil's force on it over its force constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.config import CastorConfig, DriveConfig

GRAVITY = 9.80665


@dataclass(frozen=True, slots=True)
class Electrics:
    motor_a: float  # motor (armature) amps, what the Roboteq reports as motor amps
    duty: float  # PWM duty the controller applies, 0..1
    battery_a: float  # what the controller draws from the pack


def motor_omega(drive: DriveConfig, speed_mps: float) -> float:
    """Motor speed (rad/s) for a slide speed."""
    return abs(speed_mps) * drive.gear_ratio / drive.sprocket_radius_m


def motor_amps(drive: DriveConfig, chain_force_n: float) -> float:
    """Motor current while the slide moves against ``chain_force_n``: I0 + F r / (G eta k_t)."""
    return drive.no_load_a + max(0.0, chain_force_n) / drive.force_per_amp_n


def electrics(drive: DriveConfig, speed_mps: float, amps: float, volts: float) -> Electrics:
    """Duty and battery current of a motor turning at the slide speed with ``amps`` in it."""
    if amps <= 0.0 or volts <= 0.0:
        return Electrics(max(0.0, amps), 0.0, 0.0)
    return Electrics(amps, *duty_and_battery(drive, speed_mps, amps, volts))


def duty_and_battery(drive: DriveConfig, speed_mps: float, amps: float, volts: float) -> tuple[float, float]:
    """``electrics``' duty and battery amps without the record (the simulator's tick calls it)."""
    if amps <= 0.0 or volts <= 0.0:
        return 0.0, 0.0
    duty = (drive.torque_constant_nm_per_a * motor_omega(drive, speed_mps) + amps * drive.resistance_ohm) / volts
    duty = min(1.0, max(0.0, duty))
    return duty, duty * amps


def max_speed(drive: DriveConfig, amps: float, volts: float) -> float:
    """Fastest slide speed at full duty with ``amps`` in the motor (the duty saturates above it)."""
    omega = max(0.0, volts - amps * drive.resistance_ohm) / drive.torque_constant_nm_per_a
    return omega * drive.sprocket_radius_m / drive.gear_ratio


def straight_resistance(rolling: float, castor_load_n: float, draft_n: float) -> float:
    """Both spikes holding: the frame rolls straight, pulling the tool (if lowered) with it."""
    return rolling * castor_load_n + draft_n


def turning_resistance(rolling: float, castor_load_n: float, castors: CastorConfig, s_eff: float, x_eff: float,
                       dx_du: float = 1.0) -> float:
    """One spike holding, by virtual work per metre of slide travel: A moves along the line to the
    spike by x/rho per metre and the frame rotates by s/rho^2 per metre, so a castor at r from A
    rolls |v_A + w x r|; over castor loads with their centroid at A and radius of gyration r_g that
    sums to at most N sqrt(v_A^2 + (w r_g)^2), the form used here."""
    rho2 = s_eff * s_eff + x_eff * x_eff
    if rho2 <= 0.0:
        return 0.0
    along = abs(x_eff) / math.sqrt(rho2)
    turn = castors.gyration_m * abs(s_eff) / rho2
    return rolling * castor_load_n * abs(dx_du) * math.hypot(along, turn)


def chain_force(drive: DriveConfig, spike_lateral_m: float, frame_n: float, dragged_n: float, single: bool) -> float:
    """What the chain pulls: the slide's own friction, the frame's resistance (plus the guides'
    friction against the twist when one spike holds alone), and any spike dragged through the soil."""
    twist = drive.torsion(spike_lateral_m) if single else 0.0
    return drive.rail_n + frame_n * (1.0 + twist) + dragged_n


def actuator_amps(move_a: float, n_per_a: float, force_n: float) -> float:
    """An LA25 moving against ``force_n``."""
    return move_a + max(0.0, force_n) / n_per_a

"""Soil types as named parameter sets: what the ground does to the castors, the tool and the spikes.

Each preset is a set of physical quantities (``docs/model.md`` §5 gives the equations and where
every number comes from). The paper's soil bin of compacted soil is ``loam``; the paper's turning
calibration ran on ``concrete``. What each sets:

- the castors' rolling resistance coefficient (rolling force = coefficient x castor load);
- the tool's draft: ASABE D497's form for a tine, (A + B S) per cm of depth, with S in km/h;
- what a spike holds at its set depth, and how that grows as it digs deeper (the passive pressure
  on a narrow blade grows with depth: about linearly in a cohesive soil, with its square in a
  cohesionless one). A spike holds without slipping while the pull on it is less; above, it is
  dragged and, being raked, digs deeper until it holds (the paper's self-regulating spike). So slip
  follows from the holding force against the pull, and when even the deepest the spike can dig
  holds less than the pull, it tears out and ploughs on;
- creep of a held spike under a high load ratio in a sensitive soil (wet clay), which remoulds the
  soil around it until it tears out;
- the LA25's penetration and extraction forces, from which the actuator currents follow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from hal.config import SoilConfig


@dataclass(frozen=True, slots=True)
class Soil:
    name: str
    rolling_resistance: float  # castor rolling resistance coefficient
    draft_n_per_cm: float  # tool draft per cm of working depth at zero speed (ASABE A x texture factor)
    draft_speed_per_kmh: float  # ASABE B / A: relative draft increase per km/h
    holding_n: float  # H_a: what an active spike holds at its set depth
    depth_exponent: float = 2.0  # holding ~ depth ** m: 2 cohesionless, 1 cohesive, 0 = friction only
    sensitivity: float = 1.0  # S: peak / remoulded strength; 1 = the soil does not soften
    remould_m: float = 1.0  # spike travel through the soil over which it softens (1/e)
    creep_per_m: float = 0.0  # creep of a held spike per metre pulled at a load ratio of 1
    creep_exponent: float = 8.0  # creep ~ (load / holding) ** n
    penetration_n: float = 400.0  # LA25 force to push a spike to its set depth (cone + sleeve friction)
    extraction_n: float = 150.0  # LA25 force to pull it out (sleeve friction, adhesion, suction)
    press_n: float = 0.0  # weight a set spike takes off the castors (concrete: the actuators lift the robot)
    tool_penetration_n: float = 350.0  # LA25 force to push the tool in
    hardness_gain: float = 0.4  # relative holding change per unit of hardness above the slide's middle
    hardness_wavelength_m: float = 10.0  # size of the patches of harder soil
    holding_jitter: float = 0.03  # relative spread of a spike's holding each time it is set
    slip_event_p: float = 0.03  # chance per grip (tool lowered) that a stone or root gives way
    slip_event_m: float = 0.08  # longest such slip

    def remoulded(self, travel_m: float) -> float:
        """Strength left after the spike has moved ``travel_m`` through the soil: 1 down to 1/S."""
        if self.sensitivity <= 1.0:
            return 1.0
        floor = 1.0 / self.sensitivity
        return floor + (1.0 - floor) * math.exp(-travel_m / self.remould_m)

    def holding(self, holding_n: float, depth_ratio: float, travel_m: float = 0.0) -> float:
        """What a spike holds at ``depth_ratio`` x its set depth, after moving ``travel_m`` through the soil."""
        return holding_n * max(0.0, depth_ratio) ** self.depth_exponent * self.remoulded(travel_m)

    def draft_n(self, depth_m: float, speed_mps: float) -> float:
        """ASABE D497 for a tine: F = (A + B S) x depth in cm, S in km/h."""
        return self.draft_n_per_cm * (1.0 + self.draft_speed_per_kmh * abs(speed_mps) * 3.6) * depth_m * 100.0


def slip_for(pull_n: float, holding_n: float, exponent: float, set_depth_m: float, dig_rate: float,
             max_depth_m: float) -> float:
    """Slip of a spike (that does not soften) until it holds ``pull_n``: none while the pull is below what
    it holds at its set depth; above, it digs to where holding_n (d/d_a)**m = pull at dig_rate per
    metre dragged. ``inf`` if even the deepest it can dig holds less (it tears out)."""
    if pull_n <= holding_n:
        return 0.0
    if exponent <= 0.0 or dig_rate <= 0.0:
        return math.inf
    depth = set_depth_m * (pull_n / holding_n) ** (1.0 / exponent)
    if depth > max_depth_m:
        return math.inf
    return (depth - set_depth_m) / dig_rate


# Provenance of every number: docs/model.md §5. "calibrated" = set so the paper's figures come out.
PRESETS: dict[str, Soil] = {
    # The paper's soil bin: compacted loam. FITTED: the draft (66 N per cm) to the paper's 3 A pulling
    # the implement; the holding (131 N, with the robot's spike_dig_rate) to its 4.98 m in 5 straight
    # cycles; penetration to the LA25's peaks of "generally not more than one ampere".
    "loam": Soil(
        "loam", rolling_resistance=0.06, draft_n_per_cm=66.0, draft_speed_per_kmh=0.06,
        holding_n=131.0, depth_exponent=2.0,
    ),
    # Spikes cannot go in: the actuators lift the robot onto them (paper section IV) and they hold
    # by friction, mu 0.5 x 360 N, however far they are dragged; the tine scrapes.
    "concrete": Soil(
        "concrete", rolling_resistance=0.015, draft_n_per_cm=16.0, draft_speed_per_kmh=0.0,
        holding_n=180.0, depth_exponent=0.0, penetration_n=360.0, extraction_n=0.0, press_n=360.0,
        tool_penetration_n=250.0, hardness_gain=0.0, holding_jitter=0.05, slip_event_p=0.1,
    ),
    # Dry loose sand: castors sink (high rolling resistance), a coarse soil's lower draft (ASABE
    # texture factor 0.65), cohesionless (holding ~ depth squared).
    "sand": Soil(
        "sand", rolling_resistance=0.10, draft_n_per_cm=30.0, draft_speed_per_kmh=0.06,
        holding_n=100.0, depth_exponent=2.0, penetration_n=250.0, extraction_n=60.0,
        tool_penetration_n=200.0, holding_jitter=0.04,
    ),
    # Wet clay: soft, sticky, cohesive (holding ~ depth) and sensitive (S 2.5): a held spike creeps
    # under a high load ratio, remoulds the clay around it and, pulled far enough, tears out.
    "wet_clay": Soil(
        "wet_clay", rolling_resistance=0.08, draft_n_per_cm=40.0, draft_speed_per_kmh=0.06,
        holding_n=140.0, depth_exponent=1.2, sensitivity=4.0, remould_m=0.3, creep_per_m=0.3,
        penetration_n=170.0, extraction_n=320.0, tool_penetration_n=150.0, hardness_gain=0.05,
    ),
}
PRESETS["soil"] = replace(PRESETS["loam"], name="soil")


def soil_from_config(cfg: SoilConfig) -> Soil:
    """The preset with every value the config sets explicitly laid over it."""
    overrides = {k: v for k, v in cfg.model_dump(exclude={"preset"}).items() if v is not None}
    return replace(PRESETS[cfg.preset], **overrides)

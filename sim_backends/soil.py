"""Soil presets: how far a spike slips before it grips, and how the castors resist turning.

Calibrated to the paper: on compacted soil a 1.12 m stroke pulling the tool advances the robot
about 1 m (4.98 m in 5 cycles), so both spikes slip ~0.124 m while they penetrate; turning with
one active spike and the tool raised slips little; on concrete the spikes do not penetrate but the
actuators lift the robot onto them for friction (section IV), so slips are larger.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from hal.config import SoilConfig


@dataclass(frozen=True, slots=True)
class Soil:
    slip_pull_m: float
    slip_turn_m: float
    slip_passive_m: float
    slip_jitter: float
    castor_gain0: float
    castor_lag_deg: float
    hard_gain: float = 1.0  # relative change of a spike's slip per unit of hardness above the slide's middle
    hard_wavelength_m: float = 10.0  # size of the patches of harder soil
    slip_event_p: float = 0.03  # chance per grip that the soil gives way under a spike for a while
    slip_event_m: float = 0.08  # longest such slip


PRESETS: dict[str, Soil] = {
    "soil": Soil(
        slip_pull_m=0.124, slip_turn_m=0.03, slip_passive_m=0.25, slip_jitter=0.04,
        castor_gain0=0.80, castor_lag_deg=40.0,
    ),
    "concrete": Soil(
        slip_pull_m=0.30, slip_turn_m=0.06, slip_passive_m=0.6, slip_jitter=0.08,
        castor_gain0=0.8, castor_lag_deg=30.0, hard_gain=0.0, slip_event_p=0.1,
    ),
}


def soil_from_config(cfg: SoilConfig) -> Soil:
    """The preset with every value the config sets explicitly laid over it."""
    overrides = {k: v for k, v in cfg.model_dump(exclude={"preset"}).items() if v is not None}
    return replace(PRESETS[cfg.preset], **overrides)

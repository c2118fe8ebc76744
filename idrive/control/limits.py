"""The limits the stroke sequence decides within (``idrive.control.feed.limits_for`` fills them in from
the config): its own module, so the sequence and its field half (``idrive.control.legs``) both read it."""

from __future__ import annotations

from dataclasses import dataclass, field

from idrive.control.row import NavGains


@dataclass(frozen=True, slots=True)
class Limits:
    end_margin_m: float = 0.005
    max_heading_cycles: int = 8
    nav: NavGains = field(default_factory=NavGains)
    tearout_retries: int = 2  # re-sets with a shorter stroke after a spike tear-out, then a pause
    tearout_scale: float = 0.5  # each retry's stroke, relative to the one before
    min_stroke_m: float = 0.1

"""Fault injection on the simulated robot, from a declarative schedule (a contract):

```toml
[[fault]]
at_s = 120.0         # seconds from the start of the run
device = "imu"       # slide | spike_left | spike_right | tool | imu | position | battery | can
kind = "silent"      # silent | garbage | crc | disconnect | stall | overcurrent | overtemp | sag | lost | busoff
duration_s = 5.0     # optional; default until the end
```

A fault acts where it would happen: on the world (a jammed slide, a stalled actuator, a sagging
battery, a lost prism) or on the device. A device that runs its real driver against a protocol
simulator gets the byte-level fault there (garbage on the wire, a bad checksum, the cable
pulled, a CAN bus-off frame), so the driver's own detection is what the daemon sees; a ``sim``
backend loses its frames (garbage and bad checksums never decode) or drops its link.

Unsupported combinations are refused when the schedule is read (PX4 NACKs them too), with the
entry and field named. ``FaultInjector`` applies and reverts; the timing is the caller's (the
daemon side runs it on the injected clock and publishes each begin/end on the bus).
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hal.messages import LinkState, Message
from sim_backends.world import World

DEVICES = ("slide", "spike_left", "spike_right", "tool", "imu", "position", "battery", "can")
KINDS = ("silent", "garbage", "crc", "disconnect", "stall", "overcurrent", "overtemp", "sag", "lost", "busoff")
_LINK = ("silent", "garbage", "crc", "disconnect")
ACTUATORS = ("spike_left", "spike_right", "tool")
VALID: dict[str, tuple[str, ...]] = {
    "slide": (*_LINK, "stall", "overcurrent", "overtemp"),
    **{a: (*_LINK, "stall", "overcurrent", "overtemp") for a in ACTUATORS},
    "imu": _LINK,
    "position": (*_LINK, "lost"),
    "battery": ("sag",),
    "can": ("busoff", "silent"),
}
SAG_V = 3.0  # a failing cell or a loose terminal: below the critical 22.6 V even at rest
ACTUATOR_OVERCURRENT_A = 3.0
ACTUATOR_OVERTEMP_CODE = 0x0B
ROBOTEQ_OVERHEAT = 1  # ?FF bit


class FaultScheduleError(ValueError):
    """A schedule that cannot be applied: every problem, each naming its entry and field."""

    def __init__(self, source: str, errors: list[str]) -> None:
        self.source = source
        self.errors = errors
        super().__init__(f"{source}: " + "; ".join(errors))


@dataclass(frozen=True, slots=True)
class FaultSpec:
    at_s: float
    device: str
    kind: str
    duration_s: float | None = None  # None: until the end of the run

    @property
    def end_s(self) -> float:
        return self.at_s + self.duration_s if self.duration_s is not None else float("inf")


def parse_faults(data: dict[str, Any], source: str = "faults") -> list[FaultSpec]:
    """The ``[[fault]]`` entries of a parsed TOML document, validated."""
    errors: list[str] = []
    extra = sorted(set(data) - {"fault"})
    if extra:
        errors.append(f"{', '.join(extra)}: unknown key (expected [[fault]] entries)")
    entries = data.get("fault", [])
    if not isinstance(entries, list):
        errors.append("fault: must be an array of tables ([[fault]])")
        entries = []
    out: list[FaultSpec] = []
    for i, e in enumerate(entries):
        where = f"fault[{i}]"
        if not isinstance(e, dict):
            errors.append(f"{where}: must be a table")
            continue
        bad = sorted(set(e) - {"at_s", "device", "kind", "duration_s"})
        if bad:
            errors.append(f"{where}.{bad[0]}: unknown key (expected at_s, device, kind, duration_s)")
        at, dev, kind, dur = e.get("at_s"), e.get("device"), e.get("kind"), e.get("duration_s")
        ok = True
        if not isinstance(at, int | float) or isinstance(at, bool) or at < 0:
            errors.append(f"{where}.at_s: must be a number >= 0 (got {at!r})")
            ok = False
        if dev not in DEVICES:
            errors.append(f"{where}.device: {dev!r} is not one of {' | '.join(DEVICES)}")
            ok = False
        if kind not in KINDS:
            errors.append(f"{where}.kind: {kind!r} is not one of {' | '.join(KINDS)}")
            ok = False
        elif dev in VALID and kind not in VALID[dev]:
            errors.append(f"{where}.kind: {kind!r} cannot happen to {dev} (it can: {', '.join(VALID[dev])})")
            ok = False
        if dur is not None and (not isinstance(dur, int | float) or isinstance(dur, bool) or dur <= 0):
            errors.append(f"{where}.duration_s: must be a number > 0 (got {dur!r})")
            ok = False
        if ok:
            assert isinstance(at, int | float) and isinstance(dev, str) and isinstance(kind, str)
            out.append(FaultSpec(float(at), dev, kind, float(dur) if dur is not None else None))
    if errors:
        raise FaultScheduleError(source, errors)
    return sorted(out, key=lambda f: f.at_s)


def load_faults(path: str | Path) -> list[FaultSpec]:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FaultScheduleError(str(p), ["file not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FaultScheduleError(str(p), [f"cannot read: {exc}"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise FaultScheduleError(str(p), [f"not valid TOML: {exc}"]) from None
    return parse_faults(data, str(p))


class FaultInjector:
    """Applies and reverts faults on one world and its protocol simulators (by device name)."""

    def __init__(self, world: World, simulators: dict[str, Any], publish: Callable[[Message], None],
                 now: Callable[[], float], *, stall_amps: float = 9.5, overcurrent_amps: float = 12.0) -> None:
        self.world = world
        self.sims = simulators
        self.publish = publish
        self.now = now
        self.stall_amps = stall_amps
        self.overcurrent_amps = overcurrent_amps
        self.active: list[FaultSpec] = []

    def _targets(self, spec: FaultSpec) -> tuple[str, ...]:
        return ACTUATORS if spec.device == "can" else (spec.device,)

    def apply(self, spec: FaultSpec) -> None:
        self.active.append(spec)
        self._set(spec, True)

    def revert(self, spec: FaultSpec) -> None:
        if spec in self.active:
            self.active.remove(spec)
            self._set(spec, False)

    def _set(self, spec: FaultSpec, on: bool) -> None:
        w, kind = self.world, spec.kind
        if kind in _LINK or kind == "busoff":
            for dev in self._targets(spec):
                self._link_fault(dev, kind, on)
        elif kind == "stall" and spec.device == "slide":
            w.slide_jammed = on
            w.stall_amps = self.stall_amps if on else w.default_stall_amps
        elif kind == "stall":
            w.actuators[spec.device].stalled = on
        elif kind == "overcurrent" and spec.device == "slide":
            w.extra_motor_a = self.overcurrent_amps if on else 0.0
        elif kind == "overcurrent":
            w.actuators[spec.device].extra_current_a = ACTUATOR_OVERCURRENT_A if on else 0.0
        elif kind == "overtemp" and spec.device == "slide":
            w.slide_fault_flags = (w.slide_fault_flags | ROBOTEQ_OVERHEAT) if on else \
                (w.slide_fault_flags & ~ROBOTEQ_OVERHEAT)
            sim = self.sims.get("slide")
            if sim is not None and hasattr(sim, "injected_faults"):
                sim.injected_faults = (sim.injected_faults | ROBOTEQ_OVERHEAT) if on else \
                    (sim.injected_faults & ~ROBOTEQ_OVERHEAT)
        elif kind == "overtemp":
            w.actuators[spec.device].error_code = ACTUATOR_OVERTEMP_CODE if on else 0
        elif kind == "sag":
            w.battery_sag_v = SAG_V if on else 0.0
        elif kind == "lost":
            w.prism_lost = on
            sim = self.sims.get("position")
            if sim is not None and hasattr(sim, "lost"):
                sim.lost = on

    def _link_fault(self, dev: str, kind: str, on: bool) -> None:
        """Byte level on a protocol simulator when there is one, else the sim backend's frames."""
        sim = self.sims.get(dev)
        if sim is not None and self._on_simulator(sim, dev, kind, on):
            return
        if on:
            self.world.muted.add(dev)
        else:
            self.world.muted.discard(dev)
        if kind in ("disconnect", "busoff"):
            why = "CAN bus-off (injected)" if kind == "busoff" else "disconnected (injected)"
            self.publish(LinkState(self.now(), dev, not on, "reconnected" if not on else why))

    def _on_simulator(self, sim: Any, dev: str, kind: str, on: bool) -> bool:
        if kind == "disconnect" and hasattr(sim, "unplug"):
            sim.unplug() if on else sim.replug()
            return True
        if kind == "busoff" and hasattr(sim, "inject_bus_off"):
            if on:
                sim.inject_bus_off()
            if hasattr(sim, "silence"):
                sim.silence(on)
            return True
        if kind == "silent" and hasattr(sim, "silence"):
            sim.silence(on)
            return True
        if kind == "silent" and hasattr(sim, "mute"):
            sim.mute = on
            return True
        if kind == "crc" and hasattr(sim, "corrupt_every"):
            sim.corrupt_every = 1 if on else 0
            return True
        if kind in ("silent", "garbage", "crc") and hasattr(sim, "mode"):
            sim.mode = ("silent" if kind == "silent" else "garbage") if on else "normal"
            return True
        if hasattr(sim, "async_on"):  # VN-100: its output stops; garbage on the wire while it lasts
            sim.async_on = not on
            if on and kind != "silent" and hasattr(sim, "inject"):
                sim.inject(bytes(range(0xF0, 0x100)) * 4)
            return True
        return False

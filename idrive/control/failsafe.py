"""The failsafe table: what the robot does when something goes wrong, as data and one pure function.

PX4 ``FailsafeBase`` style (prior-art.md §2, §10.7, §11): the supervisor hands a snapshot of what
it measured to ``Failsafe.evaluate(now, inputs)`` and gets back decisions; time is an argument, so
the tests drive it with explicit time. No I/O, no clock, no bus here.

- Every condition is a ``Rule``: its cause, its action, how it is detected, how long it must hold
  (debounce) and how long it must be gone before a warn or pause clears.
- Actions are ordered by severity, WARN < RETRY < PAUSE < SAFE_STOP < ESTOP; a decision's action is
  the rule's, and the supervisor executes the most severe first (the FSM records the rest). RETRY
  is the stroke sequence's own answer (``spike_tearout``: re-set the spikes on fresh soil and go on
  with a shorter stroke), escalated by the sequence to a pause when retries do not help.
- Clearing is explicit: WARN and PAUSE clear when the condition has been gone for ``clear_s``
  (a pause then *allows* a resume; nothing resumes by itself, except a pause whose rule says
  ``resumes``: the pose estimate's uncertainty, which the robot itself caused by driving without
  fixes and which clears only once the estimate has converged again); SAFE_STOP and ESTOP latch
  until a reset, and the reset is refused while the condition is still present.
- Each decision carries its cause, device and values, and its detection bound: the longest time
  from the physical event to the decision, which the fault-injection tests and the soak check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import IntEnum, StrEnum
from typing import Any

from hal.messages import quick_init


class Action(IntEnum):
    NONE = 0
    WARN = 1
    RETRY = 2
    PAUSE = 3
    SAFE_STOP = 4
    ESTOP = 5

    @property
    def label(self) -> str:
        return self.name.lower()


class Clear(StrEnum):
    WHEN_GONE = "when the condition has cleared"
    RESUMES = "when the condition has cleared, and the paused mission resumes by itself"
    ON_RESET = "on a reset, refused while the condition is present"


@dataclass(frozen=True, slots=True)
class Rule:
    cause: str
    action: Action
    detect: str  # how the condition is detected, for the table in the docs
    debounce_s: float = 0.0  # the condition must hold this long before the action
    clear_s: float = 0.0  # ... and be gone this long before a warn or pause clears
    resumes: bool = False  # a pause of this rule resumes the mission by itself when it clears

    @property
    def clear(self) -> Clear:
        if self.action > Action.PAUSE:
            return Clear.ON_RESET
        return Clear.RESUMES if self.resumes else Clear.WHEN_GONE


A = Action
RULES: dict[str, Rule] = {r.cause: r for r in (
    Rule("stale_imu", A.PAUSE, "no IMU sample for stale_n x its period", clear_s=1.0),
    Rule("stale_prism", A.WARN, "no valid prism fix for stale_n x its period (lost lock too): the pose "
         "estimator dead-reckons", clear_s=1.0),
    Rule("pose_uncertain", A.PAUSE, "the position sigma dead reckoning has added since the last fix over "
         "estimator.max_position_sigma_m; gone once back under estimator.resume_position_sigma_m",
         clear_s=1.0, resumes=True),
    Rule("stale_slide", A.SAFE_STOP, "no slide telemetry for stale_n x its period"),
    Rule("stale_actuator", A.SAFE_STOP, "no actuator state for stale_n x its period"),
    Rule("link_down", A.SAFE_STOP, "a device reports its link down (LinkState up=False)"),
    Rule("slide_overcurrent", A.SAFE_STOP, "slide motor amps over limits.motor_current_limit_a"),
    Rule("slide_stall", A.SAFE_STOP, "motor amps >= stall_a with a command and the encoder still", debounce_s=0.75),
    Rule("stroke_timeout", A.SAFE_STOP, "a stroke not finished in limits.stroke_timeout_s (FSM timer)"),
    Rule("actuator_overcurrent", A.SAFE_STOP, "actuator amps over limits.actuator_current_limit_a"),
    Rule("spike_stuck", A.SAFE_STOP, "the actuator's own over-current flag held for debounce_s", debounce_s=0.3),
    Rule("actuator_not_reached", A.SAFE_STOP, "position not reached in limits.actuator_timeout_s (FSM timer)"),
    Rule("actuator_error", A.SAFE_STOP, "a non-zero actuator error code, or an error the driver reports"),
    Rule("actuator_warning", A.WARN, "a command the actuator refused (bad_command)"),
    Rule("spike_tearout", A.RETRY, "contraction on both spikes: the frame follows less than traction.min_follow "
         "of the slide over traction.window_m, after traction.grip_within_m to dig in (pose against encoder); "
         "spikes re-set on fresh soil, the stroke shortened by traction.retry_scale; after "
         "traction.max_retries, a pause"),
    Rule("roboteq_overheat", A.SAFE_STOP, "Roboteq ?FF bit 1 (telemetry or driver DeviceFault)"),
    Rule("roboteq_overvoltage", A.SAFE_STOP, "Roboteq ?FF bit 2"),
    Rule("roboteq_undervoltage", A.SAFE_STOP, "Roboteq ?FF bit 4"),
    Rule("roboteq_short_circuit", A.ESTOP, "Roboteq ?FF bit 8"),
    Rule("roboteq_sensor_fault", A.SAFE_STOP, "Roboteq ?FF bit 32"),
    Rule("roboteq_mosfet_failure", A.ESTOP, "Roboteq ?FF bit 64"),
    Rule("roboteq_default_config", A.WARN, "Roboteq ?FF bit 128: default configuration loaded"),
    Rule("imu_fault", A.SAFE_STOP, "the IMU reports a hard fault"),
    Rule("imu_warning", A.WARN, "the IMU reports a watchdog reset"),
    Rule("device_fault", A.SAFE_STOP, "any other fault a device reports"),
    Rule("battery_low", A.WARN, "state of charge < warn_soc or volts < warn_v", debounce_s=5.0, clear_s=30.0),
    Rule("battery_critical", A.SAFE_STOP, "state of charge < crit_soc or volts < crit_v", debounce_s=10.0),
    Rule("lease_expired", A.PAUSE, "the motion owner made no call for rpc.lease_s (executed by the RPC server)"),
    Rule("tick_overrun", A.WARN, "a supervisor tick later than overrun_ticks x its period"),
    Rule("tick_stalled", A.SAFE_STOP, "a supervisor tick later than stall_s"),
    Rule("recorder_down", A.PAUSE, "the recorder cannot write: disk full, free space under recorder.min_free_mb, "
                                   "a write error (action: recorder.fault_action)", clear_s=1.0),
)}
# Causes whose action the config may choose (the rest are fixed by the table above).
CONFIGURABLE: dict[str, tuple[Action, ...]] = {"recorder_down": (A.WARN, A.PAUSE, A.SAFE_STOP)}

# Roboteq ?FF bits (drivers/roboteq/protocol.py FAULT_FLAGS) -> cause. Bit 16 is the controller's
# own e-stop state, which the daemon sets itself: not a fault.
ROBOTEQ_BITS: dict[int, str] = {1: "roboteq_overheat", 2: "roboteq_overvoltage", 4: "roboteq_undervoltage",
                                8: "roboteq_short_circuit", 32: "roboteq_sensor_fault",
                                64: "roboteq_mosfet_failure", 128: "roboteq_default_config"}
# DeviceFault kinds the drivers publish -> cause (None: not a fault).
FAULT_KINDS: dict[str, str | None] = {
    "overheat": "roboteq_overheat", "overvoltage": "roboteq_overvoltage", "undervoltage": "roboteq_undervoltage",
    "short_circuit": "roboteq_short_circuit", "sensor_fault": "roboteq_sensor_fault",
    "mosfet_failure": "roboteq_mosfet_failure", "default_config_loaded": "roboteq_default_config",
    "emergency_stop": None,
    "error_code": "actuator_error", "overcurrent": "actuator_error", "position_lost": "actuator_error",
    "emergency": "actuator_error", "address": "actuator_error", "bad_command": "actuator_warning",
    "hard_fault": "imu_fault", "watchdog_reset": "imu_warning",
}
STREAMS = ("imu", "position", "slide", "spike_left", "spike_right", "tool")
_STALE_CAUSE = {"imu": "stale_imu", "position": "stale_prism", "slide": "stale_slide"}


@dataclass(frozen=True, slots=True)
class Limits:
    """The numbers behind the rules; ``from_config`` takes them from the daemon's config."""

    tick_s: float = 0.1
    periods: dict[str, float] = field(default_factory=lambda: {
        "imu": 0.02, "position": 0.2, "slide": 0.05, "spike_left": 0.1, "spike_right": 0.1, "tool": 0.1})
    stale_n: dict[str, int] = field(default_factory=lambda: {"imu": 10, "position": 5})
    stale_n_default: int = 10
    stale_min_s: float = 0.2
    motor_limit_a: float = 10.0
    stall_a: float = 9.0
    stall_still_s: float = 0.25
    stall_stop_s: float = 0.25  # a jammed slide's chain and motor still turn while they decelerate
    stall_command: float = 0.05
    actuator_limit_a: float = 2.0
    warn_soc: float = 0.25
    crit_soc: float = 0.10
    warn_v: float = 23.2
    crit_v: float = 22.6
    soc_hysteresis: float = 0.03
    overrun_ticks: float = 3.0
    stall_s: float = 2.0
    max_position_sigma_m: float = 0.15
    resume_position_sigma_m: float = 0.03
    actions: dict[str, Action] = field(default_factory=dict)  # CONFIGURABLE causes: the config's action

    def __post_init__(self) -> None:
        for cause, action in self.actions.items():
            allowed = CONFIGURABLE.get(cause)
            if allowed is None or action not in allowed:
                choices = ", ".join(a.label for a in allowed) if allowed else "none (not configurable)"
                raise ValueError(f"failsafe action for {cause}: {Action(action).label} is not one of {choices}")
    tearout_window_s: float = 4.6  # the traction window at the slide's speed, and the pose's lag

    @classmethod
    def from_config(cls, cfg: Any) -> Limits:
        s, lim = cfg.sim, cfg.limits
        act = 1.0 / s.actuator_rate_hz
        # [recorder].fault_action (idrive.recording.config), read by name: the core imports no wing
        recorder_action = str(getattr(getattr(cfg, "recorder", None), "fault_action", "pause"))
        tearout = cfg.traction.window_m / s.slide_speed_mps + 2.0 / s.prism_rate_hz
        return cls(tick_s=1.0 / cfg.daemon.tick_hz, tearout_window_s=tearout,
                   periods={"imu": 1.0 / s.imu_rate_hz, "position": 1.0 / s.prism_rate_hz,
                            "slide": 1.0 / s.slide_rate_hz, "spike_left": act, "spike_right": act, "tool": act},
                   motor_limit_a=lim.motor_current_limit_a, stall_a=0.9 * lim.motor_current_limit_a,
                   actuator_limit_a=lim.actuator_current_limit_a,
                   max_position_sigma_m=cfg.estimator.max_position_sigma_m,
                   resume_position_sigma_m=cfg.estimator.resume_position_sigma_m,
                   actions={"recorder_down": Action[recorder_action.upper()]})

    def rule(self, cause: str) -> Rule:
        """The table's rule for ``cause``, with the action the config chose where it may."""
        rule = RULES[cause]
        action = self.actions.get(cause)
        return rule if action is None or action == rule.action else replace(rule, action=action)

    def stale_after(self, stream: str) -> float:
        return max(self.stale_min_s, self.stale_n.get(stream, self.stale_n_default) * self.periods[stream])

    def bound_s(self, cause: str, device: str = "") -> float:
        """Longest time from the physical event to the decision: detection window, debounce, one
        sample period and one tick (the table is evaluated on the supervisor's tick)."""
        rule = self.rule(cause)
        period = self.periods.get(device, max(self.periods.values()))
        window = 0.0
        if cause.startswith("stale_"):
            window = self.stale_after(device)
        elif cause == "slide_stall":
            window = self.stall_stop_s + self.stall_still_s + self.tick_s  # the encoder is read at the tick
        elif cause == "tick_stalled":
            window = self.stall_s
        elif cause == "spike_tearout":
            window = self.tearout_window_s
        return window + rule.debounce_s + period + self.tick_s + 1e-6


@quick_init
@dataclass(frozen=True, slots=True)
class SlideInput:
    motor_amps: float
    command: float
    encoder_count: int
    fault_flags: int = 0


@quick_init
@dataclass(frozen=True, slots=True)
class ActuatorInput:
    current_a: float
    overcurrent: bool = False
    error_code: int = 0


@dataclass(frozen=True, slots=True)
class Report:
    """An edge the supervisor saw since the last evaluation: a DeviceFault, a timer, a lease."""

    device: str
    kind: str  # a DeviceFault kind, or a cause of RULES
    detail: str = ""
    values: dict[str, float] = field(default_factory=dict)


@dataclass
class Inputs:
    last_seen: dict[str, float] = field(default_factory=dict)  # stream -> time of its last message
    links_down: dict[str, str] = field(default_factory=dict)  # device -> reason
    slide: SlideInput | None = None
    actuators: dict[str, ActuatorInput] = field(default_factory=dict)
    soc: float | None = None
    volts: float | None = None
    tick_late_s: float = 0.0
    reports: list[Report] = field(default_factory=list)
    recorder_down: str | None = None  # why the recorder cannot write (None: it writes, or there is none)
    position_sigma_m: float | None = None  # the estimator's, grown since the last fix (None: none to ask)


@dataclass(frozen=True, slots=True)
class Decision:
    t: float
    cause: str
    device: str
    action: Action
    reason: str
    values: dict[str, float]
    onset_t: float  # when the condition began (or the sample it was first due)
    bound_s: float
    cleared: bool = False  # True: a warn or pause whose condition has gone

    @property
    def latency_s(self) -> float:
        return self.t - self.onset_t


@dataclass
class _Active:
    decision: Decision
    present: bool = True
    gone_t: float | None = None


Key = tuple[str, str]  # (cause, device)


class Failsafe:
    """The table's memory: debounce timers and what is active. ``evaluate`` is its only input."""

    def __init__(self, limits: Limits | None = None) -> None:
        self.limits = limits or Limits()
        self.active: dict[Key, _Active] = {}
        self._since: dict[Key, float] = {}
        self._count: int | None = None
        self._count_t = 0.0
        self._stale: tuple[Limits, dict[str, float]] | None = None

    def _stale_after(self) -> dict[str, float]:
        """``limits.stale_after`` per stream, computed once per ``limits`` (evaluated at every tick)."""
        lim = self.limits
        if self._stale is None or self._stale[0] is not lim:
            self._stale = (lim, {s: lim.stale_after(s) for s in lim.periods})
        return self._stale[1]

    # ---- conditions ---------------------------------------------------------------------------
    def _conditions(self, now: float, inp: Inputs) -> dict[Key, tuple[str, dict[str, float], float]]:
        """Present conditions: key -> (reason, values, onset hint)."""
        lim = self.limits
        out: dict[Key, tuple[str, dict[str, float], float]] = {}
        stale_after = self._stale_after()
        for stream, seen in inp.last_seen.items():
            if stream in inp.links_down or stream not in lim.periods:
                continue  # a link that is down is its own, more severe, condition
            age = now - seen
            bound = stale_after[stream]
            if age > bound:
                cause = _STALE_CAUSE.get(stream, "stale_actuator")
                out[(cause, stream)] = (f"{stream}: no data for {age:.2f} s (bound {bound:.2f} s)",
                                        {"age_s": age}, seen + lim.periods[stream])
        for dev, why in inp.links_down.items():
            out[("link_down", dev)] = (f"{dev}: link down: {why}".rstrip(": "), {}, now)
        s = inp.slide
        if s is not None:
            if self._count != s.encoder_count:
                self._count, self._count_t = s.encoder_count, now
            if s.motor_amps > lim.motor_limit_a:
                out[("slide_overcurrent", "slide")] = (
                    f"slide motor current {s.motor_amps:.1f} A over the limit {lim.motor_limit_a} A",
                    {"motor_amps": s.motor_amps}, now)
            still = now - self._count_t
            if s.motor_amps >= lim.stall_a and abs(s.command) > lim.stall_command and still >= lim.stall_still_s:
                out[("slide_stall", "slide")] = (
                    f"slide stall: {s.motor_amps:.1f} A at command {s.command:+.2f}, encoder still {still:.2f} s",
                    {"motor_amps": s.motor_amps, "command": s.command, "encoder_count": float(s.encoder_count)},
                    self._count_t + lim.stall_still_s)
            for bit, cause in ROBOTEQ_BITS.items():
                if s.fault_flags & bit:
                    out[(cause, "slide")] = (f"slide: controller fault {cause.removeprefix('roboteq_')} "
                                             f"(FF={s.fault_flags})", {"fault_flags": float(s.fault_flags)}, now)
        for dev, a in inp.actuators.items():
            if a.current_a > lim.actuator_limit_a:
                out[("actuator_overcurrent", dev)] = (f"{dev}: current {a.current_a:.2f} A over the limit",
                                                      {"current_a": a.current_a}, now)
            elif a.overcurrent:
                out[("spike_stuck", dev)] = (f"{dev}: stuck: over-current at {a.current_a:.2f} A",
                                             {"current_a": a.current_a}, now)
            if a.error_code:
                out[("actuator_error", dev)] = (f"{dev}: error code {a.error_code}",
                                                {"error_code": float(a.error_code)}, now)
        self._battery(inp, out, now)
        if inp.recorder_down is not None:
            out[("recorder_down", "recorder")] = (f"recorder: {inp.recorder_down}", {}, now)
        sigma = inp.position_sigma_m
        if sigma is not None:
            # hysteresis: once active, the estimate must come back under the resume bound to count as gone
            active = ("pose_uncertain", "position") in self.active
            bound = lim.resume_position_sigma_m if active else lim.max_position_sigma_m
            if not sigma <= bound:  # inf (no fix yet) and nan count too
                shown = f"{sigma * 100:.1f} cm" if math.isfinite(sigma) else "unknown (no fix yet)"
                out[("pose_uncertain", "position")] = (
                    f"pose uncertain: position sigma {shown} over {lim.max_position_sigma_m * 100:.1f} cm",
                    {"position_sigma_m": sigma if math.isfinite(sigma) else -1.0}, now)
        if inp.tick_late_s > lim.stall_s:
            out[("tick_stalled", "supervisor")] = (f"supervisor tick {inp.tick_late_s:.2f} s late",
                                                   {"late_s": inp.tick_late_s}, now - inp.tick_late_s + lim.stall_s)
        elif inp.tick_late_s > lim.overrun_ticks * lim.tick_s:
            out[("tick_overrun", "supervisor")] = (f"supervisor tick {inp.tick_late_s * 1000:.0f} ms late",
                                                   {"late_s": inp.tick_late_s}, now)
        return out

    def _battery(self, inp: Inputs, out: dict[Key, tuple[str, dict[str, float], float]], now: float) -> None:
        lim = self.limits
        soc, volts = inp.soc, inp.volts
        if soc is None and volts is None:
            return
        # hysteresis: once active, the level must recover by soc_hysteresis to count as gone
        low_active = ("battery_low", "battery") in self.active
        h = lim.soc_hysteresis if low_active else 0.0
        crit = (soc is not None and soc < lim.crit_soc) or (volts is not None and volts < lim.crit_v)
        low = (soc is not None and soc < lim.warn_soc + h) or (volts is not None and volts < lim.warn_v + 10 * h)
        if not (low or crit):
            return  # the common case: nothing to say, so nothing formatted
        vals = {k: v for k, v in (("soc", soc), ("volts", volts)) if v is not None}
        what = f"soc {soc:.0%}" if soc is not None else ""
        what += f"{', ' if what else ''}{volts:.2f} V" if volts is not None else ""
        if crit:
            out[("battery_critical", "battery")] = (f"battery critical: {what}", vals, now)
        out[("battery_low", "battery")] = (f"battery low: {what}", vals, now)

    def _from_report(self, r: Report) -> Key | None:
        cause: str | None = r.kind if r.kind in RULES else FAULT_KINDS.get(r.kind, "device_fault")
        return None if cause is None else (cause, r.device)

    # ---- the one entry point -------------------------------------------------------------------
    def evaluate(self, now: float, inputs: Inputs) -> list[Decision]:
        """New decisions (onsets and clears), most severe first."""
        present = self._conditions(now, inputs)
        out: list[Decision] = []
        for key, (reason, values, onset) in present.items():
            since = self._since.setdefault(key, min(onset, now))
            act = self.active.get(key)
            if act is not None:
                act.present, act.gone_t = True, None
                continue
            rule = self.limits.rule(key[0])
            if now - since + 1e-9 >= rule.debounce_s:
                out.append(self._trigger(now, key, reason, values, since))
        for key in [k for k in self._since if k not in present]:
            del self._since[key]
        for r in inputs.reports:
            rkey = self._from_report(r)
            if rkey is None or rkey in self.active:
                continue
            reason = f"{r.device}: {r.kind} {r.detail}".strip() if r.kind not in RULES else (r.detail or r.kind)
            out.append(self._trigger(now, rkey, reason, dict(r.values), now))
            self.active[rkey].present = False  # an edge: nothing holds it once it is decided
            self.active[rkey].gone_t = now
        for key, act in list(self.active.items()):
            if key in present or (act.decision.t == now and act.present):
                continue
            act.present = False
            rule = self.limits.rule(key[0])
            if rule.clear is Clear.ON_RESET:
                continue
            if act.gone_t is None:
                act.gone_t = now
            if now - act.gone_t + 1e-9 >= rule.clear_s:
                del self.active[key]
                d = act.decision
                out.append(Decision(now, d.cause, d.device, d.action, f"cleared: {d.reason}", d.values,
                                    d.onset_t, d.bound_s, cleared=True))
        out.sort(key=lambda d: (d.cleared, -d.action))
        return out

    def _trigger(self, now: float, key: Key, reason: str, values: dict[str, float], onset: float) -> Decision:
        cause, device = key
        d = Decision(now, cause, device, self.limits.rule(cause).action, reason, values, onset,
                     self.limits.bound_s(cause, device))
        self.active[key] = _Active(d)
        return d

    # ---- what the supervisor asks -----------------------------------------------------------------
    def resuming(self) -> set[str]:
        """Causes whose pause resumes the mission by itself when it clears."""
        return {r.cause for r in RULES.values() if r.resumes}

    def holding_pause(self) -> list[Decision]:
        """Pause conditions still present: a resume is refused while there are any."""
        return [a.decision for a in self.active.values() if a.present and a.decision.action is Action.PAUSE]

    def reset_blockers(self) -> list[Decision]:
        """Latched conditions still present: a reset is refused while there are any."""
        return [a.decision for a in self.active.values() if a.present and a.decision.action >= Action.SAFE_STOP]

    def reset(self) -> list[Decision]:
        """An operator reset: clears every latched condition that is gone; returns the blockers."""
        blockers = self.reset_blockers()
        if not blockers:
            for key in [k for k, a in self.active.items() if a.decision.action >= Action.SAFE_STOP]:
                del self.active[key]
        return blockers

    @property
    def level(self) -> Action:
        """The most severe action in force."""
        return max((a.decision.action for a in self.active.values()), default=Action.NONE)


def table() -> list[dict[str, Any]]:
    """The table, for the docs and ``idrive fsm``-style printing."""
    return [{"cause": r.cause, "action": r.action.label, "detect": r.detect, "debounce_s": r.debounce_s,
             "clear": r.clear.value, "clear_s": r.clear_s} for r in RULES.values()]

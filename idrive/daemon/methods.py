"""The daemon's JSON-RPC methods: one strict pydantic model per method's parameters, so that
``rpc.discover`` can list every schema, and a handler that only translates into a supervisor event.

Every motion method is one synchronous ``Supervisor.dispatch``: nothing waits, so no request can
sit in front of an ``estop``. A refusal of the state machine comes back as ``AppError.REFUSED``
with the machine's own reason ("not allowed in ESTOP: reset first").
"""

from __future__ import annotations

import asyncio
import importlib.util
import math
import platform
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as pkg_version
from typing import Any, Literal

from pydantic import Field

from idrive.control._state import Event
from idrive.control.legs import begins_with_row, position_known
from idrive.control.mission import parse_mission
from idrive.daemon.missions import field_rows, list_missions, missions_dir
from idrive.daemon.surface import Session, Surface
from idrive.errors import InputError
from idrive.wire.jsonrpc import INVALID_PARAMS, AppError, Call, Dispatcher, MethodSpec, Params, RpcError

API_VERSION = 1

SpikeModeName = Literal["retracted", "passive", "active"]
ToolModeName = Literal["raised", "lowered"]


class NoParams(Params):
    pass


class ConfigGetParams(Params):
    section: str | None = Field(None, description="one top-level section, e.g. 'limits'; default all")


class MissionStartParams(Params):
    name: str = Field("rpc", max_length=200)
    field: dict[str, Any] | None = Field(None, description="as in a mission file's [field]: rows in the grid")
    steps: list[dict[str, Any]] = Field(min_length=1, max_length=1000,
                                        description="as in a mission file's [[steps]]")


class StraightParams(Params):
    cycles: int = Field(ge=1, le=10_000)
    stroke_m: float | None = Field(None, gt=0)
    tool: ToolModeName | None = None


class TurnParams(Params):
    direction: Literal["left", "right"]
    cycles: int | None = Field(None, ge=1, le=10_000)
    heading_deg: float | None = Field(None, gt=0, le=3600)
    stroke_m: float | None = Field(None, gt=0)
    tool: ToolModeName | None = None


class SpikeSetParams(Params):
    side: Literal["left", "right"]
    mode: SpikeModeName


class ToolSetParams(Params):
    mode: ToolModeName


class SlideMoveParams(Params):
    position_m: float = Field(description="target, 0 = back of the frame")


ESTOP_DEFAULT_REASON = "e-stop (rpc)"
ESTOP_REASON_MAX = 500


class EstopParams(Params):
    reason: str = Field(ESTOP_DEFAULT_REASON, min_length=1, max_length=ESTOP_REASON_MAX)


class PauseParams(Params):
    reason: str = Field("paused by operator", max_length=500)


class SubscribeParams(Params):
    topics: list[str] | None = Field(None, max_length=100, description="bus topics; null or ['*'] for all")
    max_rate_hz: float | None = Field(10.0, gt=0, description="per topic; faster messages are skipped. null: "
                                                              "every message (for event topics such as "
                                                              "/fsm/transition), up to rpc.max_rate_hz")


class UnsubscribeParams(Params):
    subscription: int


# ---- helpers ------------------------------------------------------------------------------------
def _server(call: Call) -> Surface:
    srv: Surface = call.session.server
    return srv


def _session(call: Call) -> Session:
    return call.session


def _dispatch_now(sup: Any, event: Event, source: str, payload: dict[str, Any]) -> tuple[str | None, str, str]:
    """On the control loop: the event, and the state it leaves (read in the same breath)."""
    result = sup.dispatch(event, source=source, **payload)
    return result.refused, sup.state.value, sup.fsm.phase.value


async def _dispatch(srv: Surface, call: Call, event: Event, **payload: Any) -> dict[str, Any]:
    source = f"rpc:{getattr(call.session, 'id', 0)}"
    refused, state, phase = await srv.port.call(_dispatch_now, srv.sup, event, source, payload)
    if refused:
        raise RpcError(AppError.REFUSED, refused, {"state": state, "event": event.value})
    return {"state": state, "phase": phase}


POSITION_WAIT_S = 5.0  # mission.start of a mission that begins with a row waits this long for a position


def _need_ready(srv: Surface) -> None:
    if not srv.sup.ready:
        raise RpcError(AppError.NOT_READY, "devices not ready: the HAL self-test has not passed yet "
                                           "(not every device has reported)")


async def _start(srv: Surface, call: Call, data: dict[str, Any]) -> dict[str, Any]:
    _need_ready(srv)
    try:
        mission = parse_mission(data, srv.sup.cfg.robot.stroke_m, "params")
    except InputError as exc:
        raise RpcError(INVALID_PARAMS, "Invalid params: " + "; ".join(exc.errors), exc.errors) from None
    if begins_with_row(mission):  # a start that comes a moment before the first prism fix is not refused
        for _ in range(int(POSITION_WAIT_S / 0.05)):
            if await srv.port.call(position_known, srv.sup.fsm):
                break
            await asyncio.sleep(0.05)
    out = await _dispatch(srv, call, Event.START, mission=mission)
    out["mission"] = mission.name
    return out


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def power_of(pm: Any) -> dict[str, Any]:
    """The power monitor's figures (idrive.control.power), JSON-safe (unknown figures are null)."""
    st = pm.last_status
    out: dict[str, Any] = {"volts": pm.volts, "amps": pm.amps, "power_w": pm.power_w, "peak_w": pm.peak_w,
                           "energy_wh": pm.energy_wh, "charge_ah": pm.charge_ah, "soc": pm.soc,
                           "rested": pm.rested, "battery_ah": pm.cfg.battery_ah,
                           "actuator_amps": dict(pm.actuator_amps), "cycles": pm.cycles,
                           "wh_per_cycle": _finite(pm.wh_per_cycle), "last_cycle_wh": _finite(pm.last_cycle_wh),
                           "maneuver_wh": pm.maneuver_wh, "mean_power_w": None, "autonomy_h": None,
                           "autonomy_cycles": None}
    if st is not None:
        out.update(mean_power_w=_finite(st.mean_power_w), autonomy_h=_finite(st.autonomy_h),
                   autonomy_cycles=_finite(st.autonomy_cycles))
    return out


def status_of(srv: Surface) -> dict[str, Any]:
    """A consistent snapshot: run it on the control loop (``port.call``)."""
    sup = srv.sup
    st = sup.status_record()
    slide = sup.last_slide
    return {
        "t": st.t, "state": st.state, "phase": st.phase, "step": st.step, "cycle": st.cycle,
        "reasons": list(st.reasons), "ready": sup.ready,
        "mission": sup.fsm.mission.name if sup.fsm.mission is not None else None,
        "slide_m": st.slide_m,
        "slide_speed_mps": slide.speed_mps if slide else None,
        "slide_command": slide.command if slide else None,
        "spikes": {k: v.value for k, v in sup.fsm.spikes.items()}, "tool": sup.fsm.tool.value,
        "x_m": st.x_m, "y_m": st.y_m, "heading_deg": st.heading_deg,
        "power_w": st.power_w, "energy_wh": st.energy_wh,
        "rpc": srv.summary(), "bus_dropped": sup.bus.dropped,
        "power": power_of(sup.power), "failsafe": st.failsafe,
        "recorder": st.recorder, "recorder_reason": st.recorder_reason,
        "reason_counts": dict(sup.fsm.reason_counts),
        "control": {"threaded": srv.port.threaded,
                    "tick_late_max_ms": round(1e3 * sup.tick_late_max, 3),
                    "front_records_dropped": srv.port.dropped},
        "estimator": estimator_of(sup, st.t),
        **mission_of(sup.fsm),
        # why it stands, until the next start: a pause by a lease or the recorder leaves no reason
        **sup.stops.snapshot(),
    }


_ROWS: list[tuple[Any, list[list[float]]]] = []  # the current mission's rows, computed once per mission


def mission_of(fsm: Any) -> dict[str, Any]:
    """Where in its mission the robot is: the step's maneuver and the leg's (a field's row or headland),
    the row, and the rows to draw (for the operator page's plan view)."""
    m = fsm.mission
    if m is None:
        return {"maneuver": None, "leg": None, "row": None, "steps": 0, "rows": []}
    if not _ROWS or _ROWS[0][0] is not m:
        _ROWS[:] = [(m, field_rows(m))]
    step = m.steps[fsm.step_index] if 0 <= fsm.step_index < len(m.steps) else None
    leg = fsm.leg
    return {"maneuver": step.maneuver if step is not None else None,
            "leg": getattr(leg, "maneuver", None), "row": fsm.nav_row if m.field is not None else None,
            "steps": len(m.steps), "rows": _ROWS[0][1]}


def estimator_of(sup: Any, t: float) -> dict[str, Any]:
    """The pose estimator: how sure it is, what it thinks of the gyro, what the prism gave it."""
    f = sup.pose.filter
    return {"initialised": f.initialised, "position_sigma_m": _finite(f.position_sigma_m),
            "drift_sigma_m": _finite(f.drift_sigma_m), "heading_sigma_deg": _finite(f.heading_sigma_deg),
            "gyro_bias_dps": f.bias_dps, "fixes_used": f.used, "fixes_gated": f.gated,
            "fixes_dropped": sup.pose.dropped(t), "resets": f.resets}


# ---- the methods ----------------------------------------------------------------------------------
async def m_status(call: Call, p: NoParams) -> Any:
    """State, phase, slide (position, speed), spikes, tool, pose, power, RPC and live-view counters; why the
    robot stands (pause_cause, last_stop: state, cause, reason, source, at)."""
    srv = _server(call)
    out = await srv.port.call(status_of, srv)
    live = srv.extra.get("live")  # the front's own state: read here, not on the control loop
    out["live"] = live.summary() if live is not None else None
    page = srv.extra.get("operator")
    out["operator"] = page.summary() if page is not None else None
    fleet = srv.extra.get("fleet")  # the fleet client ([fleet]): on the front too
    out["fleet"] = fleet.summary() if fleet is not None else None
    return out


async def m_version(call: Call, p: NoParams) -> Any:
    """Versions of the daemon, its API and Python."""
    try:
        v = pkg_version("idrive")
    except PackageNotFoundError:
        v = "unknown"
    return {"idrive": v, "api": API_VERSION, "jsonrpc": "2.0", "python": platform.python_version()}


async def m_config_get(call: Call, p: ConfigGetParams) -> Any:
    """The validated config the daemon runs with (maintainer)."""
    data = _server(call).sup.cfg.model_dump(mode="json")
    if p.section is None:
        return data
    if p.section not in data:
        raise RpcError(INVALID_PARAMS, f"Invalid params: section: no config section {p.section!r} "
                                       f"(have: {', '.join(sorted(data))})")
    return data[p.section]


async def m_mission_list(call: Call, p: NoParams) -> Any:
    """The mission files on offer (operator.missions_dir), each validated, with its steps: start one
    by sending its steps (and field) to mission.start."""
    sup = _server(call).sup
    return await asyncio.to_thread(list_missions, missions_dir(sup.cfg.operator.missions_dir), sup.cfg.robot.stroke_m)


async def m_mission_start(call: Call, p: MissionStartParams) -> Any:
    """Start a mission (steps as in a mission file); only from IDLE."""
    mission: dict[str, Any] = {"name": p.name, "steps": p.steps}
    if p.field is not None:
        mission["field"] = p.field
    return await _start(_server(call), call, mission)


async def m_pause(call: Call, p: PauseParams) -> Any:
    """Pause the running mission: slide stopped, actuators held."""
    return await _dispatch(_server(call), call, Event.PAUSE, reason=p.reason)


async def m_resume(call: Call, p: NoParams) -> Any:
    """Resume a paused mission from the measured state."""
    srv = _server(call)
    _need_ready(srv)
    return await _dispatch(srv, call, Event.RESUME)


async def m_abort(call: Call, p: NoParams) -> Any:
    """Abort the mission: stop, hold, back to IDLE."""
    return await _dispatch(_server(call), call, Event.ABORT)


async def m_straight(call: Call, p: StraightParams) -> Any:
    """A one-step mission: straight ahead for some cycles."""
    step = {"maneuver": "straight", **p.model_dump(exclude_none=True)}
    return await _start(_server(call), call, {"name": "maneuver.straight", "steps": [step]})


async def m_turn(call: Call, p: TurnParams) -> Any:
    """A one-step mission: turn left/right by cycles or to a heading change."""
    step = {"maneuver": "turn", **p.model_dump(exclude_none=True)}
    return await _start(_server(call), call, {"name": "maneuver.turn", "steps": [step]})


async def m_spike_set(call: Call, p: SpikeSetParams) -> Any:
    """Manual: one spike to a mode (IDLE only)."""
    srv = _server(call)
    _need_ready(srv)
    return await _dispatch(srv, call, Event.MANUAL, what="spike", side=p.side, mode=p.mode)


async def m_tool_set(call: Call, p: ToolSetParams) -> Any:
    """Manual: tool raised or lowered (IDLE only)."""
    srv = _server(call)
    _need_ready(srv)
    return await _dispatch(srv, call, Event.MANUAL, what="tool", mode=p.mode)


async def m_slide_move(call: Call, p: SlideMoveParams) -> Any:
    """Manual: slide to a position (IDLE only)."""
    srv = _server(call)
    _need_ready(srv)
    return await _dispatch(srv, call, Event.MANUAL, what="slide", target_m=p.position_m)


def estop_reason(p: EstopParams | None, raw: Any) -> tuple[str, str]:
    """The reason to stop with, and a note when the one sent could not be used as it was.

    The e-stop never fails on its params: a reason that is missing, empty, not a string, too long,
    or sent with unknown keys is replaced (or cut) and the reply says so.
    """
    if p is not None:
        return p.reason, ""
    if raw is None:
        return ESTOP_DEFAULT_REASON, ""
    value: Any = None
    extra: list[str] = []
    if isinstance(raw, dict):
        value = raw.get("reason", ESTOP_DEFAULT_REASON)
        extra = sorted(str(k)[:40] for k in raw if k != "reason")
    elif isinstance(raw, list):
        value = raw[0] if raw else ESTOP_DEFAULT_REASON
        extra = [f"{len(raw) - 1} more positional"] if len(raw) > 1 else []
    elif raw is not None:
        value = raw
    notes = [f"ignored params: {', '.join(extra[:10])}"] if extra else []
    if isinstance(value, str) and value.strip():
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            value = value.encode("utf-8", "replace").decode("utf-8")
            notes.append("reason had invalid characters (replaced)")
        if len(value) > ESTOP_REASON_MAX:
            notes.append(f"reason cut to {ESTOP_REASON_MAX} characters")
            value = value[:ESTOP_REASON_MAX]
        return value, "; ".join(notes)
    notes.append(f"reason not usable ({type(value).__name__ if not isinstance(value, str) else 'empty'}): "
                 f"replaced by {ESTOP_DEFAULT_REASON!r}")
    return ESTOP_DEFAULT_REASON, "; ".join(notes)


def _estop_now(sup: Any, source: str, reason: str) -> dict[str, Any]:
    sup.dispatch(Event.ESTOP, source=source, reason=reason)
    return {"state": sup.state.value, "reasons": list(sup.fsm.reasons)}


async def m_estop(call: Call, p: EstopParams | None) -> Any:
    """E-stop: always accepted, from any client, whatever its params; latches until estop.reset."""
    srv = _server(call)
    reason, note = estop_reason(p, call.raw)
    out = await srv.port.call(_estop_now, srv.sup, f"rpc:{getattr(call.session, 'id', 0)}", reason)
    if note:
        out["note"] = note
    return out


async def m_estop_reset(call: Call, p: NoParams) -> Any:
    """Leave ESTOP or FAULT for IDLE; nothing resumes."""
    return await _dispatch(_server(call), call, Event.RESET)


async def m_power(call: Call, p: NoParams) -> Any:
    """Battery volts and amps, power, energy used, state of charge."""
    srv = _server(call)
    return await srv.port.call(power_of, srv.sup.power)


async def m_log_rotate(call: Call, p: NoParams) -> Any:
    """Close the current recording and start a new file (maintainer): {closed, current} paths."""
    srv = _server(call)
    rec = srv.extra.get("recorder")
    if rec is None:
        if importlib.util.find_spec("idrive.recording.recorder") is None:
            raise RpcError(AppError.UNAVAILABLE, "log.rotate unavailable: this build has no recorder "
                                                 "(idrive.recording.recorder is not installed)")
        raise RpcError(AppError.UNAVAILABLE, "log.rotate unavailable: recording is off (daemon.log_dir = \"\", "
                                             "or no $STATE_DIRECTORY, $XDG_STATE_HOME or $HOME to record under)")
    if not rec.alive():
        raise RpcError(AppError.UNAVAILABLE, f"log.rotate unavailable: recording stopped ({rec.failed or 'closed'})")
    try:  # the writer thread finishes the file (ms): off the loop, so the control loop keeps its timing
        closed = await asyncio.to_thread(rec.rotate)
    except RuntimeError as exc:  # RecorderError: not recording, nothing recorded yet, no answer
        raise RpcError(AppError.UNAVAILABLE, f"log.rotate failed: {exc}") from None
    current = rec.current_file
    return {"closed": str(closed), "current": str(current) if current is not None else None}


async def m_subscribe(call: Call, p: SubscribeParams) -> Any:
    """Telemetry notifications ('telemetry') for bus topics, at most max_rate_hz per topic."""
    srv = _server(call)
    if p.max_rate_hz is not None and p.max_rate_hz > srv.cfg.max_rate_hz:
        raise RpcError(INVALID_PARAMS, f"Invalid params: max_rate_hz: {p.max_rate_hz} is over the "
                                       f"limit {srv.cfg.max_rate_hz} (rpc.max_rate_hz)")
    topics = None if p.topics is None or "*" in p.topics else list(p.topics)
    ts = await srv.subscribe(_session(call), topics, p.max_rate_hz)
    known = await srv.port.call(lambda: set(srv.bus.counts))
    return {"subscription": ts.id, "topics": topics or "*", "max_rate_hz": p.max_rate_hz,
            "not_seen_yet": sorted(set(topics or ()) - known)}


async def m_unsubscribe(call: Call, p: UnsubscribeParams) -> Any:
    """End a subscription; returns what it sent and dropped."""
    ts = _server(call).unsubscribe(_session(call), p.subscription)
    return {"subscription": ts.id, "sent": ts.sent, "throttled": ts.throttled,
            "dropped": ts.sub.dropped + ts.dropped_slow}


async def m_topics(call: Call, p: NoParams) -> Any:
    """Bus topics seen so far, with message counts."""
    srv = _server(call)
    return await srv.port.call(lambda: dict(sorted(srv.bus.counts.items())))


async def m_heartbeat(call: Call, p: NoParams) -> Any:
    """Keep this client's lease alive (any call does)."""
    srv = _server(call)
    return {"t": srv.sup.now(), "lease_s": srv.cfg.lease_s, "motion_owner": srv.motion_owner == call.session.id}


def _timing(sup: Any) -> dict[str, Any]:
    return {"t": sup.now(), "tick_hz": sup.cfg.daemon.tick_hz, "ticks": sup.tick_count,
            "tick_late_max_ms": round(1e3 * sup.tick_late_max, 3),
            "by_second": [[int(sec), round(1e3 * late, 3)] for sec, late in sup.tick_late_by_s]}


async def m_control_timing(call: Call, p: NoParams) -> Any:
    """The control tick's lateness: worst overall, and worst in each second of the last ten minutes."""
    srv = _server(call)
    out = await srv.port.call(_timing, srv.sup)
    gcw = srv.extra.get("gcwatch")
    if gcw is not None:
        out["gc"] = gcw.report()
    return out


async def m_lease_take(call: Call, p: NoParams) -> Any:
    """Take over the motion lease from the client holding it (recorded; the old holder is told)."""
    return _server(call).take_lease(_session(call))


async def m_lease_release(call: Call, p: NoParams) -> Any:
    """Give up the motion lease (its holder only): the motion it held is paused."""
    return _server(call).release_lease(_session(call))


def build_dispatcher(srv: Surface) -> Dispatcher:
    d = Dispatcher()
    V, OP, M = "viewer", "operator", "maintainer"
    table: list[tuple[str, Any, type[Params], str, bool]] = [
        ("status", m_status, NoParams, V, False),
        ("version", m_version, NoParams, V, False),
        ("topics", m_topics, NoParams, V, False),
        ("heartbeat", m_heartbeat, NoParams, V, False),
        ("subscribe", m_subscribe, SubscribeParams, V, False),
        ("unsubscribe", m_unsubscribe, UnsubscribeParams, V, False),
        ("power.status", m_power, NoParams, V, False),
        ("control.timing", m_control_timing, NoParams, V, False),
        ("estop", m_estop, EstopParams, "none", False),
        ("config.get", m_config_get, ConfigGetParams, M, False),
        ("log.rotate", m_log_rotate, NoParams, M, False),
        ("mission.list", m_mission_list, NoParams, V, False),
        ("mission.start", m_mission_start, MissionStartParams, OP, True),
        ("mission.pause", m_pause, PauseParams, OP, False),
        ("mission.resume", m_resume, NoParams, OP, True),
        ("mission.abort", m_abort, NoParams, OP, False),
        ("maneuver.straight", m_straight, StraightParams, OP, True),
        ("maneuver.turn", m_turn, TurnParams, OP, True),
        ("spike.set", m_spike_set, SpikeSetParams, OP, True),
        ("tool.set", m_tool_set, ToolSetParams, OP, True),
        ("slide.move", m_slide_move, SlideMoveParams, OP, True),
        ("estop.reset", m_estop_reset, NoParams, OP, False),
        ("lease.take", m_lease_take, NoParams, OP, False),
        ("lease.release", m_lease_release, NoParams, OP, False),
    ]
    for name, fn, model, role, motion in table:
        d.add(MethodSpec(name, model, fn, role, motion, (fn.__doc__ or "").strip(), always=name == "estop"))

    async def discover(call: Call, p: NoParams) -> Any:
        """This list: every method, its role and its parameters' JSON Schema."""
        return d.discover()

    d.add(MethodSpec("rpc.discover", NoParams, discover, V, False, "every method with its params schema"))
    return d

"""``idrive log replay FILE``: re-run the recorded inputs against today's code (ArduPilot's idea).

- The FSM: a fresh ``Machine`` (built from the config recorded in the file) gets the same
  observations the supervisor made, through the same code (``idrive.control.feed``: slide and
  actuator telemetry, the heading, the pose and its drift since the last fix from a fresh
  ``PoseEstimator`` fed the recorded IMU samples, slide telemetry and prism fixes) and the same
  calls (``/fsm/input``, the fix events a row's end waits on included), in the file's order, which
  is the bus's order. Its decisions are compared one by one with the recorded ``/fsm/transition`` records;
  every difference is reported. A recording of a simulated run replays with zero differences; a
  changed table or action shows up as the first decision that moved and everything after it.
- The codecs: the recorded raw frames (``RawFrame`` topics, present when real drivers ran) are fed
  through each device's decoder, and the decoded count is set beside the recorded messages.
- A partial recording (damaged, truncated, or a ``recover`` copy of such a file) is replayed up to its
  first hole only: past it the machine would miss inputs and every difference would be the hole's.
  The report says so (``partial``, ``reason``) and counts what was not replayed: the readable inputs
  after the hole, plus those the file's summary counts and the read could not find
  (``not_replayed``; None when nothing tells how many, as for a file cut short).
"""

from __future__ import annotations

import difflib
import json
from collections import Counter, defaultdict
from enum import Enum
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from hal.messages import ActuatorState, ImuSample, PrismFix, RawFrame, SlideTelemetry
from idrive.config import AppConfig
from idrive.control.devices import ROLE_OF
from idrive.control.records import TOPIC_TRANSITION
from idrive.errors import InputError, format_validation_error
from idrive.review.logs import read_messages
from idrive.review.reader import RECOVER_METADATA, Recording

DECODER_FOR_BACKEND = {"roboteq": "roboteq", "vn100": "vn100", "la25": "la25"}
FIELDS = ("table", "from_state", "to_state", "event", "action", "reason", "step", "cycle")
SLIDE_TOPIC, FIX_TOPIC, IMU_TOPIC = "/slide/telemetry", "/position/fix", "/imu/imu"
# what the machine was fed (``idrive.control.feed``) and decided: all a replay of the FSM reads
FSM_TOPICS = {TOPIC_TRANSITION, "/fsm/input", SLIDE_TOPIC, FIX_TOPIC, IMU_TOPIC,
              *(f"/{n}/state" for n in ROLE_OF)}


def _plain(v: Any) -> Any:
    """A recorded value and a replayed one compare as the same type: a state or an event is its name
    (a string), as the record has it, never an enum beside a string."""
    return v.value if isinstance(v, Enum) else v


def _key(tr: Any) -> tuple[Any, ...]:
    d = tr if isinstance(tr, dict) else {k: getattr(tr, k) for k in ("t", *FIELDS)}
    return (round(float(d["t"]), 6), *(_plain(d[k]) for k in FIELDS))


Messages = list[tuple[str, float, Any]]


def _config(path: str | Path, rec: Recording) -> AppConfig:
    data = rec.attachment_json("config.json")
    if not data:
        raise InputError(str(path), ["no config.json attachment: not an idrive recording"])
    try:
        return AppConfig.model_validate(data)
    except ValidationError as exc:  # a recording made before the config's ranges tightened, or edited
        raise InputError(str(path), ["config.json attachment: " + line
                                     for line in format_validation_error(exc)]) from None


def _unreadable_inputs(rec: Recording, read: int) -> int | None:
    """``/fsm/input`` messages the recording had and the read could not get: from the file's own summary,
    or for a recovered copy from what ``recover`` wrote down; None when nothing tells."""
    if rec.recovered_gaps:
        lost = json.loads(rec.metadata.get(RECOVER_METADATA, {}).get("lost_by_topic", "null") or "null")
        return int(lost.get("/fsm/input", 0)) if isinstance(lost, dict) else None
    if rec.statistics is None:
        return None
    ids = [cid for cid, ch in rec.channels.items() if ch.topic == "/fsm/input"]
    return max(0, sum(rec.statistics.channel_message_counts.get(cid, 0) for cid in ids) - read)


def replay_fsm(path: str | Path, machine_factory: Any = None,
               read: tuple[Recording, Messages] | None = None) -> dict[str, Any]:
    """Feed the recorded inputs to a fresh Machine; compare its transitions with the recorded ones.

    The sensor messages go through ``MachineFeed``, the very code the supervisor's intake feeds the
    machine with (the pose, its drift since the last fix, the actuators' modes), so the replayed
    machine observes what the recorded one did; the events and calls come from ``/fsm/input``."""
    from idrive.control._state import Event
    from idrive.control.feed import MachineFeed, limits_for
    from idrive.control.fsm import Machine
    from idrive.control.mission import Mission
    from idrive.control.pose import PoseEstimator

    rec, messages = read or read_messages(path, FSM_TOPICS)  # alone: what the machine is fed, nothing else
    cfg = _config(path, rec)
    machine = (machine_factory or Machine)(cfg.robot, limits_for(cfg))
    gaps = rec.gaps
    stop_ns = gaps[0][0] if gaps else None  # the last message read before the first hole
    epoch = float(rec.metadata.get("idrive", {}).get("clock_wall_epoch", 0.0))
    feed = MachineFeed(cfg, machine, PoseEstimator(cfg.robot, cfg.estimator))
    slide_topic, fix_topic, imu_topic = SLIDE_TOPIC, FIX_TOPIC, IMU_TOPIC
    act_topics = {f"/{n}/state": role for n, role in ROLE_OF.items()}
    recorded: list[tuple[Any, ...]] = []
    replayed: list[tuple[Any, ...]] = []
    inputs = after_hole = 0
    for topic, t, msg in messages:
        if stop_ns is not None and (t + epoch) * 1e9 > stop_ns + 500:  # log times are whole ns
            after_hole += topic == "/fsm/input"
            continue
        if topic == TOPIC_TRANSITION:
            recorded.append(_key(msg))
        elif topic == imu_topic and isinstance(msg, ImuSample):
            feed.imu(msg)
        elif topic == slide_topic and isinstance(msg, SlideTelemetry):
            feed.slide(msg)
        elif topic == fix_topic and isinstance(msg, PrismFix):
            feed.fix(msg)
        elif topic in act_topics and isinstance(msg, ActuatorState):
            feed.actuator(act_topics[topic], msg)
        elif topic == "/fsm/input":
            inputs += 1
            payload = json.loads(msg.payload)
            if msg.call == "handle":
                if isinstance(payload.get("mission"), dict):
                    payload["mission"] = Mission.model_validate(payload["mission"])
                result = machine.handle(Event(msg.arg), msg.t, **payload)
            elif msg.call == "actuator_reached":
                result = machine.actuator_reached(msg.arg, msg.t)
            else:
                result = machine.slide_arrived(msg.arg, msg.t)
            replayed += [_key(tr) for tr in result.transitions]
    diffs: list[dict[str, Any]] = []
    sm = difflib.SequenceMatcher(a=recorded, b=replayed, autojunk=False)
    for op, a0, a1, b0, b1 in sm.get_opcodes():
        if op == "equal":
            continue
        diffs.append({"op": op, "recorded_index": a0, "replayed_index": b0,
                      "recorded": [dict(zip(("t", *FIELDS), r, strict=True)) for r in recorded[a0:a1][:5]],
                      "replayed": [dict(zip(("t", *FIELDS), r, strict=True)) for r in replayed[b0:b1][:5]],
                      "count": max(a1 - a0, b1 - b0)})
    out: dict[str, Any] = {"inputs": inputs, "recorded_decisions": len(recorded),
                           "replayed_decisions": len(replayed), "differences": sum(d["count"] for d in diffs),
                           "blocks": diffs, "partial": rec.partial, "not_replayed": 0}
    if rec.partial:
        unreadable = _unreadable_inputs(rec, inputs + after_hole)
        out["not_replayed"] = None if unreadable is None else after_hole + unreadable
        if stop_ns is not None:
            why = rec.error or "a copy recovered from a damaged file"
            out["reason"] = f"a hole in the recording after t={stop_ns / 1e9 - epoch:.3f} s ({why}): replayed up to it"
        else:
            out["reason"] = f"{rec.error}: replayed what was recorded before the end; what came after is unknown"
    return out


def replay_codecs(path: str | Path, read: tuple[Recording, Messages] | None = None) -> dict[str, Any]:
    """Recorded rx frames through each device's decoder: decoded and rejected counts per device."""
    from idrive.review.decode import decoder_for

    rec, messages = read or read_messages(path)
    cfg = _config(path, rec)
    rx: dict[str, bytearray] = defaultdict(bytearray)
    can: dict[str, list[tuple[float, int, bytes]]] = defaultdict(list)
    typed: Counter[str] = Counter()
    for topic, _t, msg in messages:
        if isinstance(msg, RawFrame):
            if msg.direction == "rx" and msg.can_id is not None:
                can[msg.device].append((msg.t, msg.can_id, msg.data))  # a frame each: no byte stream
            elif msg.direction == "rx":
                rx[msg.device] += msg.data
        elif hasattr(msg, "device") and not topic.endswith(("/cmd", "/link", "/raw")):
            typed[msg.device] += 1
    out: dict[str, Any] = {}
    for device, data in rx.items():
        dev_cfg = getattr(cfg.devices, device, None)
        backend = dev_cfg.backend if dev_cfg is not None else ""
        name = DECODER_FOR_BACKEND.get(backend)
        if backend == "trimble" and dev_cfg is not None:
            name = "gsof" if str(dev_cfg.settings.get("protocol", "nmea")).lower() == "gsof" else "nmea"
        if name is None:
            out[device] = {"bytes": len(data), "skipped": f"no decoder for backend {backend!r}"}
            continue
        try:
            items = list(decoder_for(name)(bytes(data)))
        except InputError as exc:
            out[device] = {"bytes": len(data), "skipped": "; ".join(exc.errors)}
            continue
        errors = sum(1 for i in items if "error" in i)
        out[device] = {"decoder": name, "bytes": len(data), "decoded": len(items) - errors, "rejected": errors,
                       "recorded_messages": typed[device]}
    if can:
        out.update(_replay_can(cfg, can, typed))
    return out


def _replay_can(cfg: AppConfig, can: dict[str, list[tuple[float, int, bytes]]],
                typed: Counter[str]) -> dict[str, Any]:
    """CAN frames one by one through the LA25 codec, attributed as the recorded config's actuators
    were (their addresses, PGNs, layouts): a frame the codec cannot put to its actuator is rejected.
    An id above 0x7FF is read as 29-bit (J1939), else as 11-bit (CANopen): the record keeps the id only."""
    import importlib

    la25 = importlib.import_module("drivers.la25.decode")
    found = {n: getattr(cfg.devices, n).settings for n in can
             if getattr(getattr(cfg.devices, n, None), "backend", None) == "la25"}
    try:
        att = la25.Attribution.from_settings(found) if found else la25.Attribution()
    except ValueError as exc:  # a recorded config this version cannot read: say so, per device
        return {d: {"frames": len(f), "skipped": f"la25 attribution: {exc}"} for d, f in can.items()}
    out: dict[str, Any] = {}
    for device, frames in can.items():
        items = [la25.describe(la25.Frame(t, "can", cid, data, cid > 0x7FF), att) for t, cid, data in frames]
        bad = sum(1 for i in items if "error" in i or i.get("type") == "unattributed" or i.get("device") != device)
        out[device] = {"decoder": "la25", "frames": len(frames), "bytes": sum(len(f[2]) for f in frames),
                       "decoded": len(items) - bad, "rejected": bad, "recorded_messages": typed[device]}
    return out


def replay(path: str | Path) -> dict[str, Any]:
    read = read_messages(path)  # one pass over the file for both
    fsm = replay_fsm(path, read=read)
    return {"file": str(path), "fsm": fsm, "codecs": replay_codecs(path, read=read), "partial": fsm["partial"]}

"""The journal and ``/log`` tell the story: a mission, a lease that runs out, an e-stop and a reset
through the daemon, and every event found twice: in the daemon's JSON log (what journald gets) and
on ``/log`` of its recording (foxglove.Log).

In-process on virtual time, with the daemon's own logging (``configure_logging``) writing to a buffer.
"""

from __future__ import annotations

import asyncio
import io
import json
import re
from pathlib import Path
from typing import Any

import pytest
import structlog
from mcap.reader import make_reader

from idrive.daemon.ctl import Client
from idrive.daemon.service import Daemon
from idrive.logsetup import configure_logging
from idrive.review.payload import Decoder
from tests.daemon_helpers import run_in_process, sim_cfg

STRAIGHT = {"name": "one", "steps": [{"maneuver": "straight", "cycles": 1}]}
LONGER = {"name": "two", "steps": [{"maneuver": "straight", "cycles": 3}]}


async def _until(c: Client, states: set[str], timeout_s: float = 600.0) -> dict[str, Any]:
    async with asyncio.timeout(timeout_s):  # virtual seconds
        while True:
            st = await c.call("status")
            if st["state"] in states:
                return dict(st)
            await asyncio.sleep(0.5)


@pytest.fixture
def story(tmp_path: Path) -> dict[str, Any]:
    buf = io.StringIO()
    configure_logging(stream=buf, journal=False)
    log_dir = tmp_path / "rec"

    async def scenario(d: Daemon) -> dict[str, Any]:
        a = await Client.connect(tmp_path / "d.sock")
        b = await Client.connect(tmp_path / "d.sock")
        try:
            await a.call("mission.start", STRAIGHT)
            await asyncio.sleep(1.0)
            done = await _until(a, {"IDLE"})  # a's calls keep its lease
            await a.call("mission.start", LONGER)
            # a goes silent: its lease runs out (2 s) and the mission pauses
            paused = await _until(b, {"PAUSED"}, 30.0)
            await b.call("estop", {"reason": "person in the row"})
            stopped = await _until(b, {"ESTOP"}, 10.0)
            await b.call("estop.reset")
            reset = await _until(b, {"IDLE"}, 10.0)
            return {"done": done["state"], "paused": paused["state"], "stopped": stopped["state"],
                    "reset": reset["state"], "a": await a.call("heartbeat"), "b_id": (await b.call("status"))}
        finally:
            await a.close()
            await b.close()

    try:
        out = run_in_process(sim_cfg(**{"daemon.log_dir": str(log_dir), "recorder.min_free_mb": 0.0,
                                        "recorder.fsync": False}), tmp_path / "d.sock", scenario)
    finally:
        structlog.reset_defaults()
    journal = [json.loads(line) for line in buf.getvalue().splitlines() if line.startswith("{")]
    logs: list[dict[str, Any]] = []
    for path in sorted(log_dir.glob("*.mcap")):
        with path.open("rb") as f:
            for schema, ch, msg in make_reader(f).iter_messages(topics=["/log"]):
                assert schema is not None and schema.name == "foxglove.Log"
                logs.append(Decoder().as_json(ch, msg.data, schema))  # protobuf or JSON, as recorded
    return {"out": out, "journal": journal, "log": logs}


def _fields(message: str) -> dict[str, str]:
    """foxglove.Log's message is ``event k=v k="v w"`` (quoted values JSON-escaped)."""
    return {k: json.loads(v) if v.startswith('"') else v
            for k, v in re.findall(r'(\w+)=("(?:[^"\\]|\\.)*"|\S*)', message)}


EXPECTED = [  # (event, level, fields that must be there with these values, None: any value)
    ("mission_started", "info", {"mission": "one", "steps": 1, "source": None}),
    ("step_started", "info", {"mission": "one", "step": 0, "maneuver": "straight", "cycles": 1}),
    ("step_ended", "info", {"mission": "one", "step": 0, "outcome": "done", "duration_s": None}),
    ("mission_ended", "info", {"mission": "one", "outcome": "done", "state": "IDLE", "duration_s": None}),
    ("mission_started", "info", {"mission": "two", "steps": 1}),
    ("state_changed", "info", {"from_state": "IDLE", "to_state": "RUNNING", "trigger": "start"}),
    ("state_changed", "info", {"from_state": "RUNNING", "to_state": "PAUSED", "trigger": "pause"}),
    ("lease_taken", "info", {"method": "mission.start", "client": None}),
    ("lease_lost", "warning", {"cause": "expired", "client": None}),
    ("fault", "warning", {"cause": "lease_expired", "action": "pause", "device": None}),
    ("estop", "warning", {"reason": "person in the row", "from_state": "PAUSED", "source": None}),
    ("mission_ended", "info", {"mission": "two", "outcome": "estop", "state": "ESTOP"}),
    ("state_changed", "info", {"from_state": "PAUSED", "to_state": "ESTOP", "trigger": "estop"}),
    ("reset", "info", {"from_state": "ESTOP", "to_state": "IDLE", "source": None}),
]


def test_the_run_is_told_in_the_journal_and_on_the_recordings_log(story: dict[str, Any]) -> None:
    out, journal, logs = story["out"], story["journal"], story["log"]
    assert (out["done"], out["paused"], out["stopped"], out["reset"]) == ("IDLE", "PAUSED", "ESTOP", "IDLE")
    fox_level = {"info": 2, "warning": 3, "error": 4}
    for event, level, fields in EXPECTED:
        hits = [e for e in journal if e["event"] == event
                and all(k in e and (v is None or e[k] == v) for k, v in fields.items())]
        assert hits, f"journal: no {event} with {fields}: {[e for e in journal if e['event'] == event]}"
        assert all(h["level"] == level for h in hits), hits
        assert all("timestamp" in h for h in hits)
        on_log = [m for m in logs if m["message"].split(" ")[0] == event
                  and all(k in _fields(m["message"]) and (v is None or _fields(m["message"])[k] == str(v))
                          for k, v in fields.items())]
        assert on_log, f"/log: no {event} with {fields}"
        assert all(m["level"] == fox_level[level] for m in on_log)
    # the e-stop names who pressed it: an RPC client, as the daemon counts them
    estop = next(e for e in journal if e["event"] == "estop")
    assert re.fullmatch(r"rpc:\d+", estop["source"])
    # each mission begins and ends once
    assert [e["mission"] for e in journal if e["event"] == "mission_started"] == ["one", "two"]
    assert [e["outcome"] for e in journal if e["event"] == "mission_ended"] == ["done", "estop"]


def test_a_log_stream_that_cannot_be_written_never_stops_the_robot() -> None:
    """The journal runs inside the supervisor's dispatch: an e-stop must be executed even when the
    journal's stream is gone (a closed pipe, a full disk under journald)."""
    from idrive.control._state import Event
    from idrive.control.journal import Journal
    from idrive.control.sequence import Result, Transition

    class Broken:
        def __getattr__(self, level: str) -> Any:
            def fail(*_a: Any, **_k: Any) -> None:
                raise ValueError("I/O operation on closed file.")
            return fail

    j = Journal(Broken())
    res = Result(transitions=[Transition(1.0, "supervisor", "RUNNING", "ESTOP", Event.ESTOP.value, "estop", "x")])
    j.apply(res, None, "rpc:1")  # does not raise
    j.fault("stale_imu", "imu", "no sample", "safe_stop", "RUNNING", 0.1)
    assert j.log.failed == 3  # state_changed, estop, fault: counted, not raised


def test_on_the_tablet_the_control_threads_events_reach_the_journal_and_log(tmp_path: Path) -> None:
    """The control loop on its own thread (as ``idrive run`` on the tablet), real time."""
    buf = io.StringIO()
    configure_logging(stream=buf, journal=False)
    log_dir = tmp_path / "rec"
    cfg = sim_cfg(**{"daemon.log_dir": str(log_dir), "recorder.min_free_mb": 0.0, "recorder.fsync": False})

    async def main() -> str:
        d = Daemon(cfg, tmp_path / "d.sock", env={}, threaded=True)
        task = asyncio.get_running_loop().create_task(d.main())
        try:
            await asyncio.wait_for(d.wait_ready(), 30)
            c = await Client.connect(tmp_path / "d.sock")
            try:
                await c.call("mission.start", STRAIGHT)
                await asyncio.sleep(0.5)
                await c.call("estop", {"reason": "threaded stop"})
                return str(await c.call("status"))
            finally:
                await c.close()
        finally:
            d.request_stop("test over")
            assert await task == 0

    try:
        asyncio.run(main())
    finally:
        structlog.reset_defaults()
    journal = [json.loads(line) for line in buf.getvalue().splitlines() if line.startswith("{")]
    events = {e["event"] for e in journal}
    assert {"mission_started", "step_started", "estop", "mission_ended", "lease_taken"} <= events
    logs = []
    for path in sorted(log_dir.glob("*.mcap")):
        with path.open("rb") as f:
            logs += [Decoder().as_json(c, m.data, s)["message"]
                     for s, c, m in make_reader(f).iter_messages(topics=["/log"])]
    assert any(m.startswith("estop ") and 'reason="threaded stop"' in m for m in logs), logs
    assert any(m.startswith("mission_started ") for m in logs)

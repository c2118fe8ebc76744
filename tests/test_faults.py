"""Fault injection through ``simulate(..., faults=...)``: one test per fault kind, each asserting
the failsafe's action and that it came within its detection bound."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hal.messages import SlideCommand
from idrive.bench.inject import EXPECTED, FIRST_REACTION
from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.cli import main
from idrive.config import load_config
from idrive.control.failsafe import Action
from idrive.control.supervisor import Supervisor
from sim_backends.faults import VALID, FaultScheduleError, FaultSpec, parse_faults
from tests.conftest import mission

# paper-straight: prepare 0-8 s (tool lowering), set_contract 8-16 s (spikes out), contracting 16-45 s
CASES = [
    ("imu", "silent", 30.0),
    ("position", "garbage", 30.0),
    ("imu", "crc", 30.0),
    ("slide", "silent", 30.0),
    ("tool", "crc", 30.0),
    ("spike_left", "disconnect", 30.0),
    ("slide", "stall", 30.0),
    ("spike_right", "stall", 9.0),
    ("slide", "overcurrent", 30.0),
    ("tool", "overcurrent", 30.0),
    ("slide", "overtemp", 30.0),
    ("spike_left", "overtemp", 30.0),
    ("battery", "sag", 30.0),
    ("position", "lost", 30.0),
    ("can", "busoff", 30.0),
]


def run(device: str, kind: str, at_s: float, duration_s: float | None) -> tuple[dict[str, Any], list[Any]]:
    cmds: list[Any] = []

    def setup(sup: Supervisor, bus: Bus) -> None:
        bus.listen(lambda t, m: cmds.append(m), ["/slide/cmd", "/fsm/transition"])

    r = simulate(load_config(None), mission("paper-straight"), setup=setup,
                 faults=[FaultSpec(at_s, device, kind, duration_s)])
    return r, cmds


def test_every_kind_is_covered() -> None:
    assert {k for _, k, _ in CASES} == {k for kinds in VALID.values() for k in kinds}
    assert set(EXPECTED) == {(d, k) for d, kinds in VALID.items() for k in kinds}


@pytest.mark.parametrize(("device", "kind", "at_s"), CASES, ids=[f"{d}-{k}" for d, k, _ in CASES])
def test_fault_kind_reaches_its_action_within_its_bound(device: str, kind: str, at_s: float) -> None:
    cause, action = EXPECTED[(device, kind)]
    duration = 5.0 if action <= Action.PAUSE else None
    r, cmds = run(device, kind, at_s, duration)
    (inj,) = r["injected_faults"]
    first = FIRST_REACTION.get((device, kind), (cause, action))
    assert (inj["cause"], inj["reaction"]) == (first[0], first[1].label), r["faults"]
    assert inj["latency_s"] <= inj["bound_s"], inj
    final = [x for x in inj["reactions"] if x["cause"] == cause]
    assert final and final[0]["action"] == action.label and final[0]["latency_s"] <= final[0]["bound_s"], inj
    stop_t = at_s + final[0]["latency_s"]
    if action is Action.PAUSE:
        # paused, held while the fault lasted, resumed by the operator once it cleared; completed
        pause = [c for c in cmds if getattr(c, "to_state", "") == "PAUSED"]
        resume = [c for c in cmds if getattr(c, "event", "") == "resume" and c.to_state == "RUNNING"]
        assert len(pause) == 1 and len(resume) == 1 and resume[0].t >= at_s + duration
        drives = [c for c in cmds if isinstance(c, SlideCommand) and c.kind == "drive" and c.value != 0.0
                  and pause[0].t < c.t < resume[0].t]
        assert drives == []  # nothing moved without a fresh command
        assert r["final_state"] == "IDLE" and r["cycles"] == 5
    elif action is Action.WARN:
        # a lost prism for 5 s: the estimator dead-reckons through it (well within its bound), no pause
        assert not [c for c in cmds if getattr(c, "to_state", "") == "PAUSED"]
        assert r["final_state"] == "IDLE" and r["cycles"] == 5
        assert "pose_uncertain" not in [f.get("cause") for f in r["faults"]]
    else:
        assert r["final_state"] == "FAULT"
        after = [c for c in cmds if isinstance(c, SlideCommand) and c.t >= stop_t - 1e-6]
        stops = [i for i, c in enumerate(after) if c.kind in ("stop", "estop")]
        assert stops and after[stops[0]].t == pytest.approx(stop_t, abs=1e-3)
        assert not [c for c in after[stops[0]:] if c.kind == "drive" and c.value != 0.0]
    if (device, kind) == ("battery", "sag"):
        assert [x["cause"] for x in inj["reactions"]] == ["battery_low", "battery_critical"]


def test_schedule_errors_name_entry_and_field() -> None:
    with pytest.raises(FaultScheduleError) as exc:
        parse_faults({"fault": [{"at_s": -1, "device": "imu", "kind": "silent"},
                                {"at_s": 1.0, "device": "imu", "kind": "stall"},
                                {"at_s": 1.0, "device": "wheel", "kind": "silent", "duration_s": 0},
                                {"at_s": 1.0, "device": "imu", "kind": "silent", "color": "red"}]})
    errs = exc.value.errors
    assert errs[0].startswith("fault[0].at_s: must be a number >= 0")
    assert errs[1].startswith("fault[1].kind: 'stall' cannot happen to imu")
    assert errs[2].startswith("fault[2].device: 'wheel' is not one of slide | spike_left")
    assert errs[3].startswith("fault[2].duration_s: must be a number > 0")
    assert errs[4].startswith("fault[3].color: unknown key")
    assert parse_faults({"fault": [{"at_s": 5, "device": "can", "kind": "busoff"},
                                   {"at_s": 1, "device": "battery", "kind": "sag", "duration_s": 2}]}) == [
        FaultSpec(1.0, "battery", "sag", 2.0), FaultSpec(5.0, "can", "busoff", None)]


def test_cli_faults_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "f.toml"
    f.write_text('[[fault]]\nat_s = 30.0\ndevice = "slide"\nkind = "overtemp"\n')
    assert main(["simulate", str(Path("configs/missions/paper-straight.toml")), "--json", "--faults", str(f)]) == 3
    import json

    out = json.loads(capsys.readouterr().out)
    assert out["final_state"] == "FAULT" and out["injected_faults"][0]["reaction"] == "safe_stop"
    f.write_text('[[fault]]\nat_s = 30.0\ndevice = "imu"\nkind = "sag"\n')
    assert main(["simulate", "configs/missions/paper-straight.toml", "--faults", str(f)]) == 2
    err = capsys.readouterr().err
    assert "fault[0].kind: 'sag' cannot happen to imu" in err and "Traceback" not in err

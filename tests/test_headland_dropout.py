"""A headland advance that stops inside a prism dropout waits for a fix before the next row, as a row's end does.

The advance between a headland's two turns is stopped closed loop on the estimated pose. In a
dropout that estimate is dead reckoning, centimetres off the frame, and the second turn then lands
the robot off the next row's line (15 s dropouts every 40 s once put a row's start 7.4 cm off it).
Now the robot stands where the advance stopped, decides on a fresh fix (``await_fix``), and plans
the advance again from there: done within a centimetre, or on, or back.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any

import pytest

from idrive.bench.inject import injector_for, resume_when_clear
from idrive.bench.nav import TruthLog, config_for
from idrive.bench.simulate import simulate
from idrive.bus import Bus
from idrive.control._state import Phase
from idrive.control.mission import parse_mission
from idrive.control.nav import AdvanceLeg
from idrive.control.records import LegRecord
from idrive.control.row import Line
from idrive.control.sequence import Transition
from idrive.control.supervisor import Supervisor
from sim_backends.faults import FaultSpec

BLIND_S = 15.0
LEFT_M = 0.12  # the prism goes blind this far before the advance's end (3 s of slide): it ends inside the dropout


def _left_m(sup: Supervisor) -> float:
    """How far the advance's closed-loop stroke still has to go (inf: no such stroke under way)."""
    tgt, pose = sup.ctrl.target, sup.pose.last
    if not (isinstance(sup.fsm.leg, AdvanceLeg) and sup.fsm.phase in (Phase.CONTRACTING, Phase.EXPANDING)
            and tgt is not None and tgt.distance is not None and pose is not None):
        return math.inf
    x0, y0, ux, uy, dist = tgt.distance
    return dist - ((pose.x_m - x0) * ux + (pose.y_m - y0) * uy)


def _field() -> Any:
    return parse_mission({"name": "two-rows", "field": {"origin": [0.0, 0.0], "heading_deg": 37.0},
                          "steps": [{"maneuver": "field", "rows": 2, "length_m": 1.5, "first_turn": "left"}]}, 1.12)


def _run(seed: int) -> tuple[dict[str, Any], TruthLog, list[Any], dict[str, float]]:
    # the hard gyro (bias, walk, noise) and prism latency; the only dropout is the one timed here
    cfg = config_for(seed, True, prism_dropout_s=0.0, prism_dropout_every_s=0.0, prism_outlier_p=0.0)
    seen: list[Any] = []
    blind: dict[str, float] = {}

    async def blind_the_advance(sup: Supervisor) -> None:
        await sup.wait_ready()
        inj = injector_for(sup)
        while _left_m(sup) > LEFT_M:
            await asyncio.sleep(0.05)
        spec = FaultSpec(sup.now(), "position", "lost", BLIND_S)
        blind.update(t0=sup.now(), t1=spec.end_s)
        inj.apply(spec)
        await sup.clock.sleep_until(spec.end_s)
        inj.revert(spec)
        await resume_when_clear(sup)

    log = TruthLog()

    def setup(sup: Supervisor, bus: Bus) -> None:
        log.attach(bus)
        bus.listen(lambda _t, m: seen.append(m), ["/fsm/transition", "/nav/leg"])

    r = simulate(cfg, _field(), setup=setup, truth=True, extra_tasks=[blind_the_advance])
    return r, log, seen, blind


@pytest.mark.parametrize("seed", [1, 2])
def test_an_advance_that_stops_in_a_dropout_ends_on_a_fresh_fix(seed: int) -> None:
    r, log, seen, blind = _run(seed)
    assert r["final_state"] == "IDLE" and "t0" in blind
    moves = [m for m in seen if isinstance(m, Transition) and m.table == "sequence"]
    legs = [m for m in seen if isinstance(m, LegRecord)]
    (advance_end,) = [g for g in legs if g.kind == "advance" and g.event == "end"]
    # it stopped while blind, stood, and waited: the wait began inside the dropout
    waits = [m for m in moves if m.from_state == "step_end" and m.to_state == "await_fix"]
    assert waits and blind["t0"] < waits[0].t < blind["t1"]
    # the advance ended only with fixes back: on a fresh one, after the dropout
    assert advance_end.t >= blind["t1"]
    # the next row starts on its line (the truth's reference point), as a headland without a dropout does
    (row1,) = [g for g in legs if g.kind == "row" and g.event == "begin" and g.row == 1]
    start = log.at(row1.t)
    assert start is not None
    offset = Line(row1.line_ox, row1.line_oy, row1.line_heading_deg).cross_track(start[0], start[1])
    assert abs(offset) < 0.02, offset
    assert all(abs(row["truth_max_m"]) < 0.03 for row in log.rows())

"""The loop's wake-up grid (``hal.clock``): periodic work and watchdogs share one wake-up per period."""

from __future__ import annotations

import asyncio
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.clock import WATCH_GRID_S, Clock, grid_after, sleep_to_grid
from idrive.vtime import run_virtual

periods = st.sampled_from([0.005, 0.02, 0.25, 0.1, 1 / 3])


@given(st.floats(0.0, 1e6, allow_nan=False), periods)
def test_grid_after_is_the_next_whole_multiple(t: float, period: float) -> None:
    g = grid_after(t, period)
    assert t < g <= t + period * (1 + 1e-9) + 1e-9
    n = g / period
    assert abs(n - round(n)) < 1e-6 * max(1.0, n)


def test_a_watchdog_sleeps_to_the_grid_at_or_after_its_deadline() -> None:
    async def main() -> list[tuple[float, float]]:
        loop = asyncio.get_running_loop()
        await asyncio.sleep(0.0137)  # the clock starts off the loop's grid
        clock = Clock()
        out = []
        for deadline in (0.1, 0.2063, 0.5, 1.0 - 0.0137):
            await clock.sleep_on_grid(deadline)
            out.append((deadline, loop.time()))
        return out

    woke = run_virtual(main())
    t0 = 0.0137
    for deadline, at in woke:
        due = deadline + t0
        assert due - 1e-9 <= at < due + WATCH_GRID_S, (deadline, at)  # at most one grid period late
        n = at / WATCH_GRID_S
        assert math.isclose(n, round(n), abs_tol=1e-6), at  # on the loop's grid
    assert woke[-1][1] == pytest.approx(1.0)  # a deadline on the grid is kept to the instant


def test_a_loop_without_a_clock_sleeps_to_its_grid() -> None:
    async def main() -> list[float]:
        loop = asyncio.get_running_loop()
        await asyncio.sleep(0.0137)
        out = []
        for _ in range(3):
            await sleep_to_grid(0.25)
            out.append(loop.time())
        return out

    assert run_virtual(main()) == pytest.approx([0.25, 0.5, 0.75])  # the next instant each time, never the same

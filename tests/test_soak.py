"""A short soak in CI, one simulated hour in pieces (the 24-hour one is run by hand:
``idrive soak --hours 24 --faults random``)."""

from __future__ import annotations

import pytest

from idrive.bench.soak import run_soak


# One simulated hour in four pieces of 15 min (four robots, seeds whose random schedules inject faults):
# each piece stays well inside the per-test timeout on a loaded machine, and xdist spreads them.
@pytest.mark.parametrize("seed", [3, 4, 6, 8])
def test_a_quarter_hour_with_random_faults_is_clean(seed: int) -> None:
    r = run_soak(0.25, seed=seed, faults="random")
    assert r["clean"], r["violations"]
    assert r["simulated_s"] >= 900.0 and r["missions"] >= 2 and r["faults_injected"] >= 1
    assert sum(r["reactions"].values()) + r["latent"] == r["faults_injected"]
    assert r["max_latency_ratio"] <= 1.0 and r["leaked_tasks"] == 0
    assert r["messages"] > 150_000 and r["recorded"] == r["messages"] and r["recorder_dropped"] == 0
    assert r["run_time_s"] > 0


def test_soak_catches_a_broken_invariant(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The monitor can fail: a supervisor that ignores safe stops is caught moving in FAULT."""
    import idrive.control.supervisor as sv

    def no_halt(self, *a, **k):  # type: ignore[no-untyped-def]
        return None

    monkeypatch.setattr(sv.Supervisor, "safe_stop", no_halt)
    import idrive.control.fsm as fsm

    monkeypatch.setattr(fsm.Machine, "_a_safe_stop", lambda self, ev, payload, result: None)
    r = run_soak(0.3, seed=3, faults="random", record=False)
    assert not r["clean"] and any("in FAULT" in v for v in r["violations"])

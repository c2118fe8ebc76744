"""A short soak in CI (the 24-hour one is run by hand: ``idrive soak --hours 24 --faults random``)."""

from __future__ import annotations

from idrive.bench.soak import run_soak


def test_one_simulated_hour_with_random_faults_is_clean() -> None:
    r = run_soak(1.0, seed=3, faults="random")
    assert r["clean"], r["violations"]
    assert r["simulated_s"] >= 3600.0 and r["missions"] >= 5 and r["faults_injected"] >= 4
    assert sum(r["reactions"].values()) + r["latent"] == r["faults_injected"]
    assert r["max_latency_ratio"] <= 1.0 and r["leaked_tasks"] == 0
    assert r["messages"] > 500_000 and r["recorded"] == r["messages"] and r["recorder_dropped"] == 0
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

"""idrive calibrate finds what was planted, or says it cannot and what to record.

Recordings are simulated with the castor effect and the sensor noise on (the defaults), with
parameters moved by ±30 % from the config the fit starts from; the fit must bring each back within
5 % with an interval that holds it, or leave it out and name the maneuver that would make it
identifiable. The coverage over many planted sets is tools/calibration-coverage's (docs/model.md §9):
too many fits for the suite.
"""

from __future__ import annotations

import math
import re
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hal.config import RobotGeometry
from idrive.bench.simulate import simulate
from idrive.cli import main
from idrive.config import DEFAULT_CONFIG, load_config, validate_config
from idrive.control.mission import Mission, StraightStep, TurnStep
from idrive.review import fitting
from idrive.review.calibrate import (
    OTHER_SIDE,
    PARAMS,
    Calibration,
    StrokeData,
    calibrate_runs,
    fit,
    held_differences,
    predicted,
    read,
)
from idrive.review.calibrate_straight import TOOL_RAISED
from sim_backends.soil import PRESETS

# its module fixtures are costly: under xdist every test of the file runs on one worker
pytestmark = pytest.mark.xdist_group("test_calibrate")

NOMINAL = RobotGeometry()  # where the fits start from
TRUE = {"y1_m": NOMINAL.y1_m * 1.3, "y2_m": NOMINAL.y2_m * 0.7, "z1_m": NOMINAL.z1_m * 1.3, "z2_m": NOMINAL.z2_m * 0.7}
# per soil: the factors planted on its preset (directions that keep the spikes slipping)
SOIL_PLANT = {"loam": {"holding_n": 1.3, "draft_n_per_cm": 1.3, "rolling_resistance": 0.7},
              "sand": {"holding_n": 0.7, "draft_n_per_cm": 1.3, "rolling_resistance": 0.7}}


def soil_truth(soil: str) -> dict[str, float]:
    return {k: getattr(PRESETS[soil], k) * f for k, f in SOIL_PLANT[soil].items()}


def _record_turn(args: tuple[str, int, str]) -> str:
    direction, seed, path = args
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["robot"].update(TRUE)
    data["sim"]["seed"] = seed
    m = Mission(name=direction, steps=[TurnStep(maneuver="turn", direction=direction, cycles=4)])
    assert simulate(validate_config(data), m, log_path=path)["final_state"] == "IDLE"
    return path


def _record_straight(args: tuple[str, str, int, str]) -> str:
    soil, tool, seed, path = args
    ov = {"sim.seed": seed, "sim.soil.preset": soil, **{f"sim.soil.{k}": v for k, v in soil_truth(soil).items()}}
    m = Mission(name=tool, steps=[StraightStep(maneuver="straight", cycles=3, tool=tool)])
    assert simulate(load_config(None, ov), m, log_path=path)["final_state"] == "IDLE"
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two 4-cycle turns (left, right) and, per soil, 3 straight cycles with the tool lowered and raised."""
    d = tmp_path_factory.mktemp("cal")
    turns = [("left", 1, str(d / "turn-left.mcap")), ("right", 2, str(d / "turn-right.mcap"))]
    straights = [(soil, tool, seed, str(d / f"{soil}-{tool}.mcap"))
                 for seed, (soil, tool) in enumerate(((s, t) for s in SOIL_PLANT for t in ("lowered", "raised")), 3)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        a = pool.map(_record_turn, turns)
        b = pool.map(_record_straight, straights)
        paths = [*a, *b]
    return {Path(p).stem: Path(p) for p in paths}


Read = tuple[RobotGeometry, dict[str, Any], list[Any]]


@pytest.fixture(scope="module")
def reads(logs: dict[str, Path]) -> dict[str, Read]:
    """Each recording read once (decoding MCAP is the slow part): what ``read`` gives for it."""
    return {name: read([str(p)]) for name, p in logs.items()}


@pytest.fixture(scope="module")
def runs(reads: dict[str, Read]) -> dict[str, list[tuple[str, float, object]]]:
    """Each recording's messages; the fits below run on these."""
    return {name: r[2][0] for name, r in reads.items()}


def calibrate(runs: dict[str, list[tuple[str, float, object]]], *names: str) -> Calibration:
    return calibrate_runs(NOMINAL, [runs[n] for n in names])


# ---- turning ---------------------------------------------------------------------------------------
def test_turns_to_both_sides_give_all_four_shifts_back_within_5_percent(runs: dict[str, list]) -> None:
    f = calibrate(runs, "turn-left", "turn-right").turn
    assert f is not None
    assert f.warnings == [] and f.sides == (-1, 1)
    assert f.used == 12 and f.strokes == 16  # the first cycle of each turn: castors swivelling, left out
    for k, v in TRUE.items():
        e = f.estimates[k]
        assert e.fitted and e.within(v, 0.05), (k, e, v)
        assert e.low <= v <= e.high, (k, e, v)  # the interval holds what was planted
        assert e.high - e.low < 0.15 * v  # and is narrow enough to say something
    assert f.gain == pytest.approx(1.0, abs=0.01) and f.rms_deg < 0.06  # the IMU's 0.05° noise
    assert f.checked  # the strokes' own spread is in the intervals, not the noise alone
    # the simulator's slide samples (20 Hz on a 50 Hz tick) run 0..10 ms behind their stamps: 5 ms on average
    assert -0.010 < f.sync_s < 0.0
    snippet = tomllib.loads(f.toml())["robot"]
    assert set(snippet) == set(PARAMS)
    assert snippet["z2_m"] == pytest.approx(TRUE["z2_m"], rel=0.05)


ONE_SIDE = ("not identifiable from turns to one side only (scaling A's distance from the spike leaves every "
            f"heading curve the same): {OTHER_SIDE}")


def test_turns_to_one_side_print_no_shifts(runs: dict[str, list]) -> None:
    """Every shift has a share in what one side cannot see: none is printed, not even y1 and y2 "given"
    z held at the config (they would carry the config's error: +32 % on y1 from a 30 % wrong z)."""
    f = calibrate(runs, "turn-left").turn
    assert f is not None
    assert f.warnings == [f"y1_m, y2_m, z1_m, z2_m: {ONE_SIDE}"]
    assert f.fitted == () and f.params == {}
    for k in PARAMS:
        e = f.estimates[k]
        assert not e.fitted and math.isnan(e.value) and e.note == ONE_SIDE
    assert tomllib.loads(f.toml())["robot"] == {}  # nothing to paste
    assert f.toml().splitlines()[1] == f"# y1_m, y2_m, z1_m, z2_m: {ONE_SIDE}"
    # holding z (--fit y1,y2) hides the unseen direction without showing it: still no y
    held = calibrate_runs(NOMINAL, [runs["turn-left"]], ("y1_m", "y2_m")).turn
    assert held is not None and held.fitted == () and tomllib.loads(held.toml())["robot"] == {}
    assert held.estimates["y1_m"].note.startswith(ONE_SIDE + " (holding the others with --fit does not help")


def _synthetic(geo: RobotGeometry, p: dict[str, float], sides: tuple[int, ...], noise: float = 0.0,
               seed: int = 1, sync: float = 0.0) -> list[StrokeData]:
    rng = np.random.default_rng(seed)
    out = []
    for side in sides:
        for kind in ("contraction", "expansion", "contraction", "expansion"):
            u = list(np.linspace(1.1, 0.01, 400) if kind == "contraction" else np.linspace(0.01, 1.1, 400))
            s = StrokeData(kind, side if kind == "expansion" else -side, u, [0.0] * 400, turned_before_deg=90.0)
            if sync:
                s.v = [0.0415 if kind == "expansion" else -0.0415] * 400
            for _ in range(3):  # the castors' share follows the turn measured: settle it on the curve itself
                s.dtheta = list(clean := predicted(geo, p, s, 1.0, sync=sync))
            s.dtheta = list(clean + rng.normal(0.0, noise, len(u)))
            out.append(s)
    return out


def test_the_blind_direction_is_found_from_the_jacobian() -> None:
    truth = {"y1_m": 0.2, "y2_m": 0.1, "z1_m": 0.03, "z2_m": 0.01}
    both = fit(NOMINAL, _synthetic(NOMINAL, truth, (1, -1)))
    assert both.warnings == [] and all(abs(both.params[k] - v) < 1e-4 for k, v in truth.items())
    one = fit(NOMINAL, _synthetic(NOMINAL, truth, (1,)))
    assert OTHER_SIDE in one.warnings[0] and one.fitted == ()
    # what one side cannot see: another set of shifts with the same heading curves, far apart
    s, x2, L = NOMINAL.spike_lateral_m, NOMINAL.x2_m - NOMINAL.spike_trail_m, NOMINAL.stroke_m
    k = 1.08
    z2 = s - k * (s - truth["z2_m"])
    z1 = z2 + k * (truth["z1_m"] - truth["z2_m"])
    y2 = x2 - k * (x2 - truth["y2_m"])
    y1 = y2 + L - k * (L - (truth["y1_m"] - truth["y2_m"]))
    twin = {"y1_m": y1, "y2_m": y2, "z1_m": z1, "z2_m": z2}
    stroke = _synthetic(NOMINAL, truth, (1,))[1]
    a, b = predicted(NOMINAL, truth, stroke, 1.0), predicted(NOMINAL, twin, stroke, 1.0)
    assert np.max(np.abs(a - b)) < 1e-3 and abs(y1 - truth["y1_m"]) > 0.05


def test_shifts_are_bounded_physically() -> None:
    """Curves that ask for A to shift backwards (negative y) get y = 0 and a warning, never a negative
    number in the snippet."""
    bad = {"y1_m": -0.06, "y2_m": -0.08, "z1_m": 0.0, "z2_m": 0.0}
    geo = NOMINAL.model_copy(update={"y1_m": 0.0, "y2_m": 0.0, "z1_m": 0.0, "z2_m": 0.0})
    f = fit(NOMINAL, _synthetic(geo, bad, (1, -1), noise=0.02))
    assert all(e.value >= 0.0 for k, e in f.estimates.items() if k.startswith("y"))
    assert any(w.startswith("y2_m refused: it ended on its physical bound") for w in f.warnings)
    assert not f.estimates["y2_m"].fitted and "y2_m" not in tomllib.loads(f.toml())["robot"]


def test_a_slide_running_behind_the_imu_is_fitted_not_read_as_a_shift() -> None:
    """5 ms between the slide's stamps and the IMU's is 0.2 mm of slide travel: unmodelled, the
    expansions read it as a shift (y1 +0.5 %, y2 +0.3 % in the simulator, four times y2's interval then).
    The contractions, which have no shift, tell the offset apart."""
    truth = {"y1_m": 0.2, "y2_m": 0.1, "z1_m": 0.03, "z2_m": 0.01}
    f = fit(NOMINAL, _synthetic(NOMINAL, truth, (1, -1), sync=-0.005))
    assert f.sync_s == pytest.approx(-0.005, abs=5e-4)
    # unmodelled, y1 and y2 would each be 0.2 mm (0.0415 m/s x 5 ms) off
    assert all(abs(f.params[k] - v) < 2e-5 for k, v in truth.items()), f.params
    assert f.nuisance["sync_s"].fitted and f.warnings == []


def test_intervals_hold_when_the_strokes_differ_not_only_the_samples() -> None:
    """Each series (a stroke) gets its own error besides the samples' white noise, as where a spike's
    tip sits in the soil differs from grip to grip. The white-noise interval (even inflated for the
    samples' autocorrelation) counts 200 samples per series as 200 draws and covers two thirds of the
    time; the cluster-robust one covers as it claims."""
    x = np.linspace(0.0, 1.0, 200)
    covered = white = 0
    trials = 150
    for seed in range(trials):
        rng = np.random.default_rng(seed)
        ys = [(1.0 + rng.normal(0.0, 0.05)) * x + 0.5 * x**2 + rng.normal(0.0, 0.05, len(x)) for _ in range(8)]

        def residuals(p: np.ndarray, ys: list[np.ndarray] = ys) -> np.ndarray:
            return np.concatenate([p[0] * x + p[1] * x**2 - y for y in ys])

        r = fitting.fit(residuals, ["a", "b"], [0.8, 0.3], [-10, -10], [10, 10], [0.01, 0.01], blocks=[len(x)] * 8)
        lo, hi = r.intervals()["a"]
        covered += lo <= 1.0 <= hi
        white += abs(r.x[0] - 1.0) <= 1.96 * math.sqrt(r.covariance()[0, 0])
    assert covered / trials >= 0.9 and white / trials <= 0.75, (covered, white)


def test_t_quantiles() -> None:
    for dof, t in ((1, 12.706), (2, 4.303), (3, 3.182), (5, 2.571), (10, 2.228), (30, 2.042), (1e6, 1.960)):
        assert fitting.t_quantile(dof) == pytest.approx(t, rel=2e-3)


def test_the_fit_starts_from_the_shipped_config_never_the_recordings(reads: dict[str, Read]) -> None:
    """A simulated recording's attached config holds the planted values: a fit that started there, or
    held anything at them, would report the answer it was handed."""
    geo, attached, _runs = reads["turn-left"]
    assert attached["robot"]["y1_m"] == pytest.approx(TRUE["y1_m"])
    assert geo == load_config(None).robot and geo.y1_m == NOMINAL.y1_m != TRUE["y1_m"]


def test_a_recording_of_another_robot_is_named() -> None:
    """What the fit holds (the frame's geometry, the castors) comes from the start config; where the
    recording's robot had other values, the user is told which and how to start from theirs."""
    other = NOMINAL.model_dump()
    other["spike_trail_m"] = 0.08
    other["castors"]["crosswise_gain"] = 0.6
    assert held_differences(NOMINAL, {"robot": other}, "run.mcap") == [
        "run.mcap: its robot had spike_trail_m = 0.08, castors.crosswise_gain = 0.6, unlike the config the fit "
        "starts from, which it holds: pass --config with this robot's config if the recording's is right"]
    shifted = {**NOMINAL.model_dump(), "y1_m": 0.2}  # the shifts are what the fit is for: not a difference
    assert held_differences(NOMINAL, {"robot": shifted}, "run.mcap") == []


def test_cli_from_one_side_prints_no_shift(logs: dict[str, Path], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "robot.toml"
    assert main(["calibrate", str(logs["turn-left"]), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert re.search(r"[yz][12]_m\s*=", text) is None, text  # no shift with a number, printed or commented
    assert f"  y1_m: {ONE_SIDE}" in text and f"# y1_m, y2_m, z1_m, z2_m: {ONE_SIDE}" in text
    assert "note: the fit starts from the shipped default config's [robot] (sim.toml)" in text
    assert tomllib.loads(out.read_text()) == {"robot": {}}


def test_cli_prints_values_intervals_and_snippets(logs: dict[str, Path], tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "robot.toml"
    files = [str(logs["turn-left"]), str(logs["turn-right"]), str(logs["loam-lowered"]), str(logs["loam-raised"])]
    # the command line, from the files: the same fits
    assert main(["calibrate", *files, "--config", str(DEFAULT_CONFIG), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "95 %" in text and "residual" in text and "[robot]" in text and "[sim.soil]" in text
    written = tomllib.loads(out.read_text())
    assert written["robot"]["y2_m"] == pytest.approx(TRUE["y2_m"], rel=0.05)
    assert written["sim"]["soil"]["draft_n_per_cm"] == pytest.approx(soil_truth("loam")["draft_n_per_cm"], rel=0.05)
    assert main(["calibrate", str(logs["turn-left"]), "--fit", "y1,q9"]) == 2


# ---- slip and draft --------------------------------------------------------------------------------
@pytest.mark.parametrize("soil", sorted(SOIL_PLANT))
def test_slip_and_draft_come_back_within_5_percent(runs: dict[str, list], soil: str) -> None:
    cal = calibrate(runs, f"{soil}-lowered", f"{soil}-raised")
    s = cal.straight
    assert s is not None and s.warnings == [] and s.strokes == 6
    for k, v in soil_truth(soil).items():
        e = s.estimates[k]
        assert e.fitted and e.within(v, 0.05), (soil, k, e, v)
        assert e.low < v < e.high or e.within(v, 0.02)
    assert s.return_a == pytest.approx(1.5, abs=0.05)  # the slide alone: the paper's return current


@pytest.mark.parametrize("soil", sorted(SOIL_PLANT))
def test_lowered_runs_alone_cannot_split_draft_from_rolling(runs: dict[str, list], soil: str) -> None:
    cal = calibrate(runs, f"{soil}-lowered")
    s = cal.straight
    assert s is not None
    assert not s.estimates["rolling_resistance"].fitted and not s.estimates["draft_n_per_cm"].fitted
    assert any(w.endswith(TOOL_RAISED) for w in s.warnings)
    assert math.isnan(s.estimates["draft_n_per_cm"].value)
    # what slipped still tells what the spikes hold
    assert s.estimates["holding_n"].within(soil_truth(soil)["holding_n"], 0.05)
    assert "draft_n_per_cm" not in tomllib.loads(s.toml())["sim"]["soil"]


def test_raised_runs_alone_cannot_tell_the_holding(runs: dict[str, list]) -> None:
    cal = calibrate(runs, "loam-raised")
    s = cal.straight
    assert s is not None and s.estimates["rolling_resistance"].within(soil_truth("loam")["rolling_resistance"], 0.05)
    assert not s.estimates["holding_n"].fitted and "the spikes did not slip" in s.estimates["holding_n"].note
    assert "record a straight run with the tool lowered" in s.estimates["holding_n"].note

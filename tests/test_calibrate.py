"""idrive calibrate: logs simulated with known shifts give them back; the model's symmetry, shown."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from hal.config import RobotGeometry
from idrive.bench.simulate import simulate
from idrive.cli import main
from idrive.config import DEFAULT_CONFIG, ROOT, validate_config
from idrive.control.mission import load_mission
from idrive.review.calibrate import PARAMS, StrokeData, calibrate_files, predicted

TRUE = {"y1_m": 0.20, "y2_m": 0.36}  # the nominal config says 0.25, 0.30


@pytest.fixture(scope="module")
def turn_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["robot"].update(TRUE)
    # castor gain 1: the castors' swivel lag is a separate effect the paper's model does not have
    data["sim"].setdefault("soil", {})["castor_gain0"] = 1.0
    cfg = validate_config(data)
    d = tmp_path_factory.mktemp("cal")
    paths = []
    for seed, direction in ((1, "left"), (2, "right")):
        mission = load_mission(ROOT / "configs" / "missions" / "paper-turn.toml", 1.12)
        if direction == "right":
            mission = mission.model_copy(update={"steps": [mission.steps[0].model_copy(update={"direction": "right"})]})
        cfg_s = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"seed": seed})})
        p = d / f"turn-{direction}.mcap"
        assert simulate(cfg_s, mission, log_path=str(p))["final_state"] == "IDLE"
        paths.append(p)
    return paths


def test_round_trip_within_10_percent(turn_logs: list[Path]) -> None:
    fit = calibrate_files([str(p) for p in turn_logs], geo=RobotGeometry())  # start from the nominal values
    for k, v in TRUE.items():
        assert fit.params[k] == pytest.approx(v, rel=0.10), k
        assert fit.params[k] == pytest.approx(v, rel=0.03), k  # in fact much better than 10 %
    assert fit.rms_deg < 0.2 and fit.strokes == 12
    assert fit.gain == pytest.approx(1.0, abs=0.02)
    snippet = tomllib.loads(fit.toml())["robot"]
    assert set(snippet) == set(PARAMS) and snippet["z1_m"] == 0.03


def test_cli_prints_values_residual_and_snippet(turn_logs: list[Path], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "robot.toml"
    assert main(["calibrate", str(turn_logs[0]), "--config", str(DEFAULT_CONFIG), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "y1_m = 0.2" in text and "residual" in text and "[robot]" in text
    assert tomllib.loads(out.read_text())["robot"]["y2_m"] == pytest.approx(0.36, rel=0.1)
    assert main(["calibrate", str(turn_logs[0]), "--fit", "y1,q9"]) == 2


def test_only_two_of_the_four_shifts_are_identifiable() -> None:
    """tan(phi) is a ratio of linear functions of u: scaling numerator and denominator together
    (a 1-parameter family), and the unknown reference angle, leave every heading curve unchanged."""
    geo = RobotGeometry()
    s, x2, L = geo.spike_lateral_m, geo.x2_m, geo.stroke_m
    p0 = {"y1_m": 0.25, "y2_m": 0.30, "z1_m": 0.03, "z2_m": 0.03}
    k = 1.08  # another set of shifts: s_eff and x_eff both scaled by k
    z2 = s - k * (s - p0["z2_m"])
    z1 = z2 + k * (p0["z1_m"] - p0["z2_m"])
    y2 = x2 - k * (x2 - p0["y2_m"])
    y1 = y2 + L - k * (L - (p0["y1_m"] - p0["y2_m"]))
    p1 = {"y1_m": y1, "y2_m": y2, "z1_m": z1, "z2_m": z2}
    stroke = StrokeData("expansion", [0.05 + i * 0.01 for i in range(100)], [0.0] * 100)
    a, b = predicted(geo, p0, stroke, 1.0), predicted(geo, p1, stroke, 1.0)
    assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < 1e-9
    assert abs(y1 - p0["y1_m"]) > 0.05 and not math.isclose(z2, p0["z2_m"])  # yet they differ a lot

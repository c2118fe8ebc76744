"""``idrive calibrate FILE...``: fit the turning model's shifts (y1, y2, z1, z2) to recorded turns.

The model (paper eqs. 1–2, ``idrive.control.cycle.predicted_turn_deg``, ``sim_backends.kinematics``): with
one spike gripping, the frame turns about it so that the angle phi(u) of the spike seen from the
centre of resistance A follows the slide position u: tan phi = s_eff(u) / x_eff(u), with
x_eff = x2 + u - y(u) and s_eff = s - z(u); during an expansion A shifts linearly from (y2, z2) at
the back to (y1, z1) at the front, during a contraction it does not shift. A stroke turns the frame
by g · (phi(u_grip) - phi(u)), g the castor gain (1 in the paper's model).

What is fitted: every turning stroke's *curve* (heading against slide position, from the IMU and
the slide telemetry), from a reference sample just after the spike gripped (so the slip before the
grip does not matter). Contraction strokes depend on the design geometry only and give the gain g;
expansion strokes give the shifts.

Identifiability, said plainly: heading curves determine only **two** combinations of
(y1, y2, z1, z2): tan phi is a ratio of two linear functions of u, and angle differences fix it up
to one more degree of freedom (the Jacobian has rank 2; ``tests/test_calibrate.py`` checks it).
So two of the four are fitted and the other two are held at their configured values: by default
y1 and y2 (the large, weight-transfer shifts along the axis), holding z1 and z2; ``--fit z1,z2``
or any other pair is allowed. More data cannot lift this: it is the model's own symmetry.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any

from hal.config import RobotGeometry
from hal.messages import ImuSample, SlideTelemetry
from idrive.control.pose import YawUnwrapper
from idrive.control.records import StrokeRecord
from idrive.errors import InputError

PARAMS = ("y1_m", "y2_m", "z1_m", "z2_m")
MIN_TURN_DEG = 2.0  # strokes turning less than this are straight ones: not used
GRIP_DEG = 0.3  # the reference sample: the first after the heading moved this much


@dataclass
class StrokeData:
    kind: str
    u: list[float]  # slide positions from the reference sample on
    dtheta: list[float]  # measured turn since the reference sample, degrees, positive


@dataclass
class Fit:
    params: dict[str, float]
    fitted: tuple[str, ...]
    gain: float
    rms_deg: float
    points: int
    strokes: int
    per_stroke: list[dict[str, Any]] = field(default_factory=list)

    def toml(self) -> str:
        lines = ["[robot]  # from idrive calibrate: " + ", ".join(self.fitted) + " fitted, the rest held"]
        lines += [f"{k} = {self.params[k]:.4f}" for k in PARAMS]
        return "\n".join(lines) + "\n"


def _phi(geo: RobotGeometry, p: dict[str, float], u: float, expansion: bool) -> float:
    if expansion:
        f = u / geo.stroke_m
        y = p["y2_m"] + (p["y1_m"] - p["y2_m"]) * f
        z = p["z2_m"] + (p["z1_m"] - p["z2_m"]) * f
    else:
        y = z = 0.0
    return math.atan2(geo.spike_lateral_m - z, geo.x2_m + u - y)


def predicted(geo: RobotGeometry, p: dict[str, float], s: StrokeData, gain: float) -> list[float]:
    exp = s.kind == "expansion"
    ref = _phi(geo, p, s.u[0], exp)
    sign = 1.0 if exp else -1.0
    return [gain * sign * math.degrees(ref - _phi(geo, p, u, exp)) for u in s.u]


def extract(messages: list[tuple[str, float, Any]]) -> list[StrokeData]:
    """The turning strokes of a recording, as (u, turn) curves from the grip on."""
    slide = [(m.t, m.position_m) for topic, _t, m in messages if isinstance(m, SlideTelemetry)]
    unwrap = YawUnwrapper()
    heading = [(m.t, unwrap.update(m.yaw_deg)) for _topic, _t, m in messages if isinstance(m, ImuSample)]
    strokes = [m for _topic, _t, m in messages if isinstance(m, StrokeRecord)]
    ht = [h[0] for h in heading]

    def heading_at(t: float) -> float:
        i = bisect.bisect_left(ht, t)
        if i <= 0:
            return heading[0][1]
        if i >= len(ht):
            return heading[-1][1]
        (t0, h0), (t1, h1) = heading[i - 1], heading[i]
        return h0 + (h1 - h0) * (t - t0) / (t1 - t0) if t1 > t0 else h1

    out: list[StrokeData] = []
    for st in strokes:
        if abs(st.heading_change_deg) < MIN_TURN_DEG or not heading:
            continue
        sign = 1.0 if st.heading_change_deg > 0 else -1.0
        samples = [(u, sign * heading_at(t)) for t, u in slide if st.t_start <= t <= st.t]
        if len(samples) < 5:
            continue
        h0 = samples[0][1]
        start = next((i for i, (_u, h) in enumerate(samples) if h - h0 > GRIP_DEG), None)
        if start is None or len(samples) - start < 5:
            continue
        ref_h = samples[start][1]
        out.append(StrokeData(st.kind, [u for u, _h in samples[start:]], [h - ref_h for _u, h in samples[start:]]))
    return out


def _solve(a: list[list[float]], b: list[float]) -> list[float]:
    n = len(b)
    m = [[*row, b[i]] for i, row in enumerate(a)]
    for c in range(n):
        piv = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[piv] = m[piv], m[c]
        if abs(m[c][c]) < 1e-300:
            raise ArithmeticError("singular normal equations")
        for r in range(n):
            if r != c:
                k = m[r][c] / m[c][c]
                m[r] = [x - k * y for x, y in zip(m[r], m[c], strict=True)]
    return [m[i][n] / m[i][i] for i in range(n)]


def _residuals(geo: RobotGeometry, p: dict[str, float], data: list[StrokeData], gain: float) -> list[float]:
    r: list[float] = []
    for s in data:
        r += [pr - me for pr, me in zip(predicted(geo, p, s, gain), s.dtheta, strict=True)]
    return r


def fit(geo: RobotGeometry, data: list[StrokeData], fit_params: tuple[str, ...] = ("y1_m", "y2_m")) -> Fit:
    if not data:
        raise InputError("calibrate", ["no turning strokes in the recordings (a turn step is needed)"])
    unknown = [p for p in fit_params if p not in PARAMS]
    if unknown or len(fit_params) != 2:
        raise InputError("calibrate", [f"--fit: two of {', '.join(p[:2] for p in PARAMS)}; got {fit_params}"])
    p = {k: float(getattr(geo, k)) for k in PARAMS}
    contractions = [s for s in data if s.kind == "contraction"]
    expansions = [s for s in data if s.kind == "expansion"]
    gain = 1.0
    if contractions:  # least-squares gain: measured = g * model, the model needing no shifts
        num = den = 0.0
        for s in contractions:
            model = predicted(geo, p, s, 1.0)
            num += sum(m * d for m, d in zip(model, s.dtheta, strict=True))
            den += sum(m * m for m in model)
        gain = num / den if den > 0 else 1.0
    if not expansions:
        raise InputError("calibrate", ["no turning expansion strokes: the shifts act only during expansion"])
    lam = 1e-3
    cost = sum(x * x for x in _residuals(geo, p, expansions, gain))
    for _ in range(100):
        r = _residuals(geo, p, expansions, gain)
        jac = []
        for k in fit_params:
            q = dict(p)
            q[k] += 1e-6
            jac.append([(a - b) / 1e-6 for a, b in zip(_residuals(geo, q, expansions, gain), r, strict=True)])
        jtj = [[sum(a * b for a, b in zip(ji, jj, strict=True)) for jj in jac] for ji in jac]
        jtr = [sum(a * b for a, b in zip(ji, r, strict=True)) for ji in jac]
        for i in range(len(jtj)):
            jtj[i][i] *= 1.0 + lam
        step = _solve(jtj, [-x for x in jtr])
        trial = dict(p)
        for k, d in zip(fit_params, step, strict=True):
            trial[k] += d
        try:
            new_cost = sum(x * x for x in _residuals(geo, trial, expansions, gain))
        except (ValueError, ZeroDivisionError):
            new_cost = math.inf
        if new_cost < cost:
            p, lam = trial, lam / 3
            done = cost - new_cost < 1e-12 * max(cost, 1e-12)
            cost = new_cost
            if done:
                break
        else:
            lam *= 10
            if lam > 1e8:
                break
    n = sum(len(s.u) for s in expansions)
    per = []
    for s in data:
        pr = predicted(geo, p, s, gain)
        per.append({"kind": s.kind, "measured_deg": round(s.dtheta[-1], 3), "model_deg": round(pr[-1], 3)})
    return Fit(p, tuple(fit_params), gain, math.sqrt(cost / max(n, 1)), n, len(data), per)


def calibrate_files(paths: list[str], fit_params: tuple[str, ...] = ("y1_m", "y2_m"),
                    geo: RobotGeometry | None = None) -> Fit:
    """Fit over every turning stroke of every file; the geometry comes from the first file's config."""
    from idrive.review.logs import iter_messages, scan

    data: list[StrokeData] = []
    for path in paths:
        if geo is None:
            cfg = scan(path).attachment_json("config.json")
            if not cfg:
                raise InputError(path, ["no config.json attachment: not an idrive recording"])
            geo = RobotGeometry.model_validate(cfg["robot"])
        data += extract(list(iter_messages(path, {"/slide/telemetry", "/imu/imu", "/stroke"})))
    assert geo is not None
    return fit(geo, data, fit_params)

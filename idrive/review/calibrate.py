"""``idrive calibrate FILE...``: fit the turning model to recorded turns, and slip and draft to straight runs.

Turning (paper eqs. 1-2, ``docs/model.md`` §3): with one spike holding, the frame turns about the
spike's tip so that the angle phi(u) of the tip seen from the centre of resistance A follows the
slide position u: tan phi = s_eff(u) / x_eff(u), x_eff = x2 - trail + u - y(u), s_eff = s - side z(u)
(side +1 for the left spike). During an expansion A shifts linearly from (y2, z2) at the back to
(y1, z1) at the front; during a contraction it does not shift. A stroke turns the frame by
g (phi(u_ref) - phi(u)), g a gain the contractions determine (1 if the design geometry is right).

What is fitted: every turning stroke's heading curve (IMU heading against slide position) from a
reference sample just after the spike bit, so the slip before it does not matter. Strokes in which
the castors still swivel (the first of a turn, docs/model.md §4) are left out: the castor effect
is real and on, but it is not the shifts.

Identifiability, said plainly: a heading curve sees only the ratio s_eff / x_eff, and with z in the
body frame, turns to one side leave one combination of (y1, y2, z1, z2) unseen (scaling A's
distance from the spike), and every one of the four has a share in it. Turns to both sides see all
four. The fit finds the unseen directions from the Jacobian itself; a shift with a share in one is
not identifiable, and it is left out of the result and of the ``[robot]`` snippet, with the reason
and the maneuver that would show it. It is not held at its configured value and the others fitted
"given" it: the others would then carry the configured value's error (from one side, with z held
30 % off, y1 came out 32 % high) inside intervals that say nothing of it. Every fitted value is bounded physically
(0 <= y < x - trail, |z| < s) and comes with a 95 % interval (``idrive.review.fitting``: the wider
of the white-noise interval and the cluster-robust one over strokes).

Two nuisances are fitted with the shifts, because each biases them if left out. Each recording's
IMU drift (a gyro bias turns the heading slowly, which over a stroke would pass for a shift). And
the time offset between the slide's positions and the IMU's headings (``sync_s``): a heading
belongs to the slide position stamped ``sync_s`` later. Devices stamp their samples on arrival or
on a polling grid, so one runs behind the other by some milliseconds (the simulator's slide,
sampled at 20 Hz on a 50 Hz tick, by 5 ms on average); during an expansion 5 ms of slide travel
(0.2 mm) reads as a shift, and left out it biased y1 and y2 by +0.5 % and +0.3 % (four times the
interval y2 then claimed). The contractions, which have no shift, see the offset on its own.

The fit starts from the config given, or the shipped default's ``[robot]``: never from the
recording's own attached config, which in a simulated recording holds the answer.

Straight runs (slip and draft): ``idrive.review.calibrate_straight``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hal.config import RobotGeometry
from hal.messages import ImuSample, SlideTelemetry
from idrive.control.pose import YawUnwrapper
from idrive.control.records import StrokeRecord
from idrive.errors import InputError
from idrive.review import calibrate_straight, fitting

PARAMS = ("y1_m", "y2_m", "z1_m", "z2_m")
MIN_TURN_DEG = 2.0  # strokes turning less than this are straight ones: not used here
GRIP_DEG = 0.3  # the reference sample: the first after the heading moved this much
SWIVELLED = 4.0  # a stroke is used once the turn has gone on for this many castor swivel angles
MIN_SAMPLES = 5
DRIFT_MAX = 0.05  # deg/s: a VN-100's gyro bias is far below this
SYNC_MAX_S = 0.25  # the slide's and the IMU's stamps are this far apart at most (a sample period or two)
SYNC_WARN_S = 0.05
SPEED_WINDOW_S = 0.25  # half-width of the window the slide's speed is taken over (its samples jitter)
SCALE = {"y1_m": 0.01, "y2_m": 0.01, "z1_m": 0.01, "z2_m": 0.01, "gain": 0.01, "sync_s": 0.001}
OTHER_SIDE = "record a turn to the other side"


@dataclass
class StrokeData:
    kind: str  # contraction | expansion
    side: int  # the holding spike: +1 left, -1 right
    u: list[float]  # slide positions from the reference sample on
    dtheta: list[float]  # measured turn since the reference sample, degrees, counter-clockwise
    used: bool = True  # False: the castors were still swivelling
    turned_before_deg: float = 0.0  # turning of this maneuver before the reference sample
    t: list[float] = field(default_factory=list)  # the samples' times (for the IMU's drift)
    run: int = 0  # which recording: each has its own IMU drift
    v: list[float] = field(default_factory=list)  # the slide's speed at the samples, m/s (for the time offset)


@dataclass
class Estimate:
    value: float
    low: float
    high: float
    fitted: bool  # False: held at the configured value
    note: str = ""

    def within(self, truth: float, rel: float) -> bool:
        return abs(self.value - truth) <= rel * abs(truth)


@dataclass
class Fit:
    params: dict[str, float]  # the shifts the data determine, and those held as asked (--fit); no others
    estimates: dict[str, Estimate]
    gain: float
    rms_deg: float
    points: int
    strokes: int
    used: int
    sides: tuple[int, ...]
    warnings: list[str] = field(default_factory=list)
    per_stroke: list[dict[str, Any]] = field(default_factory=list)
    nuisance: dict[str, Estimate] = field(default_factory=dict)  # gain, sync_s: fitted, never for the config
    checked: bool = True  # the intervals include the strokes' own spread (cluster-robust), not the noise alone

    @property
    def fitted(self) -> tuple[str, ...]:
        return tuple(k for k in PARAMS if self.estimates[k].fitted)

    @property
    def sync_s(self) -> float:
        return self.nuisance["sync_s"].value if "sync_s" in self.nuisance else 0.0

    def toml(self) -> str:
        """A ``[robot]`` snippet of the fitted values only; the others are comments saying why, with no
        number where the data could not tell one."""
        lines = ["[robot]  # from idrive calibrate: " + (", ".join(self.fitted) or "nothing") + " fitted"]
        why: dict[str, list[str]] = {}
        for k in PARAMS:
            e = self.estimates[k]
            if e.fitted:
                lines.append(f"{k} = {e.value:.4f}  # 95 % {e.low:.4f} .. {e.high:.4f}")
            else:
                why.setdefault(e.note, []).append(k)
        lines += [f"# {', '.join(names)}: {note}" for note, names in why.items()]
        return "\n".join(lines) + "\n"


# ---- the model -----------------------------------------------------------------------------------
def _phi(geo: RobotGeometry, p: dict[str, float], u: float, expansion: bool, side: int) -> float:
    if expansion:
        f = u / geo.stroke_m
        y = p["y2_m"] + (p["y1_m"] - p["y2_m"]) * f
        z = p["z2_m"] + (p["z1_m"] - p["z2_m"]) * f
    else:
        y = z = 0.0
    return math.atan2(side * (geo.spike_lateral_m - side * z), geo.x2_m - geo.spike_trail_m + u - y)


def _phis(geo: RobotGeometry, p: dict[str, float], u: np.ndarray, expansion: bool, side: int) -> np.ndarray:
    if expansion:
        f = u / geo.stroke_m
        y = p["y2_m"] + (p["y1_m"] - p["y2_m"]) * f
        z = p["z2_m"] + (p["z1_m"] - p["z2_m"]) * f
    else:
        y = z = np.zeros_like(u)
    return np.arctan2(side * (geo.spike_lateral_m - side * z), geo.x2_m - geo.spike_trail_m + u - y)


def castor_gain(geo: RobotGeometry, s: StrokeData) -> np.ndarray:
    """The castors' share of the model's rotation at each sample (docs/model.md §4), from how far the
    turn has gone (measured): crosswise_gain + (1 - crosswise_gain)(1 - exp(-turned / swivel))."""
    c = geo.castors
    turned = s.turned_before_deg + np.abs(np.asarray(s.dtheta))
    return c.crosswise_gain + (1.0 - c.crosswise_gain) * (1.0 - np.exp(-turned / c.swivel_deg))


def predicted(geo: RobotGeometry, p: dict[str, float], s: StrokeData, gain: float, drift: float = 0.0,
              castors: bool = True, sync: float = 0.0) -> np.ndarray:
    """The model's turn since the reference sample, degrees, at each of the stroke's samples; ``sync``:
    the heading stamped t belongs to the slide position stamped t + sync."""
    u = np.asarray(s.u, float)
    if sync and s.v:
        u = u + np.asarray(s.v, float) * sync
    model = -np.degrees(_phis(geo, p, u, s.kind == "expansion", s.side))
    model -= model[0]
    if castors:
        steps = np.diff(model, prepend=model[0]) * castor_gain(geo, s)
        model = np.cumsum(steps)
    out = gain * model
    if drift and s.t:
        t = np.asarray(s.t, float)
        out = out + drift * (t - t[0])
    return out


def bounds(geo: RobotGeometry) -> dict[str, tuple[float, float]]:
    """Physical bounds: A shifts forward during expansion (y >= 0) but the tip stays ahead of it
    (x - trail - y > 2 cm, and no shift longer than the stroke); sideways, A stays between the spikes."""
    ymax = min(geo.stroke_m, geo.x2_m - geo.spike_trail_m - 0.02)
    zmax = geo.spike_lateral_m - 0.02
    return {"y1_m": (0.0, ymax), "y2_m": (0.0, ymax), "z1_m": (-zmax, zmax), "z2_m": (-zmax, zmax),
            "gain": (0.5, 1.5)}


# ---- the data -------------------------------------------------------------------------------------
def extract(messages: list[tuple[str, float, Any]], geo: RobotGeometry | None = None, run: int = 0) -> list[StrokeData]:
    """The turning strokes of a recording, as (u, turn) curves from the grip on."""
    geo = geo or RobotGeometry()
    slide = [(m.t, m.position_m) for _topic, _t, m in messages if isinstance(m, SlideTelemetry)]
    unwrap = YawUnwrapper()
    heading = [(m.t, unwrap.update(m.yaw_deg)) for _topic, _t, m in messages if isinstance(m, ImuSample)]
    strokes = sorted((m for _topic, _t, m in messages if isinstance(m, StrokeRecord)), key=lambda s: s.t_start)
    st_t = [s[0] for s in slide]
    ht = [h[0] for h in heading]

    def slide_at(t: float) -> float | None:
        """The slide position at an IMU sample's time (the slide moves smoothly; the IMU is faster)."""
        i = bisect.bisect_left(st_t, t)
        if i <= 0 or i >= len(st_t):
            return None
        (t0, u0), (t1, u1) = slide[i - 1], slide[i]
        return u0 + (u1 - u0) * (t - t0) / (t1 - t0) if t1 > t0 else u1

    out: list[StrokeData] = []
    turned, turn_sign = 0.0, 0
    swivel = geo.castors.swivel_deg
    for st in strokes:
        if abs(st.heading_change_deg) < MIN_TURN_DEG or not heading or st.kind not in ("contraction", "expansion"):
            turned, turn_sign = 0.0, 0  # straight travel swings the castors back in line
            continue
        sign = 1 if st.heading_change_deg > 0 else -1
        if sign != turn_sign:
            turned, turn_sign = 0.0, sign
        before = turned
        turned += abs(st.heading_change_deg)
        i0, i1 = bisect.bisect_left(ht, st.t_start), bisect.bisect_right(ht, st.t)
        samples = [(u, h, t) for t, h in heading[i0:i1] if (u := slide_at(t)) is not None]
        if len(samples) < MIN_SAMPLES:
            continue
        h0 = samples[0][1]
        start = next((i for i, (_u, h, _t) in enumerate(samples) if sign * (h - h0) > GRIP_DEG), None)
        if start is None or len(samples) - start < MIN_SAMPLES:
            continue
        ref_h = samples[start][1]
        side = -sign if st.kind == "contraction" else sign
        turned_ref = before + sign * (ref_h - h0)
        speed = _speed(np.asarray([t for _u, _h, t in samples]), np.asarray([u for u, _h, _t in samples]))
        out.append(StrokeData(st.kind, side, [u for u, _h, _t in samples[start:]],
                              [h - ref_h for _u, h, _t in samples[start:]],
                              used=turned_ref >= SWIVELLED * swivel, turned_before_deg=turned_ref,
                              t=[t for _u, _h, t in samples[start:]], run=run, v=[float(v) for v in speed[start:]]))
    return out


def _speed(t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The slide's speed at each sample, over a window of +-SPEED_WINDOW_S (clipped to the stroke): the
    slide's samples come on a grid of their own, so a slope between neighbours jitters."""
    lo = np.maximum(t - SPEED_WINDOW_S, t[0])
    hi = np.minimum(t + SPEED_WINDOW_S, t[-1])
    du = np.interp(hi, t, u) - np.interp(lo, t, u)
    span = hi - lo
    return np.divide(du, span, out=np.zeros_like(du), where=span > 0)


# ---- the fit --------------------------------------------------------------------------------------
def _blind_message(blind: list[dict[str, float]], sides: tuple[int, ...]) -> str:
    names = sorted({n for d in blind for n in d if n in PARAMS}, key=PARAMS.index)
    if len(sides) < 2 and names:
        return (f"{', '.join(names)}: not identifiable from turns to one side only (scaling A's distance "
                f"from the spike leaves every heading curve the same): {OTHER_SIDE}")
    return f"{', '.join(names) or 'gain'}: not identifiable from these strokes: record a longer turn (more cycles)"


def fit(geo: RobotGeometry, data: list[StrokeData], fit_params: tuple[str, ...] = PARAMS) -> Fit:
    """The shifts in ``fit_params`` from the strokes (the rest held at ``geo``'s values, as asked), each
    one the data determine with its 95 % interval; the others left out, with why."""
    unknown = [p for p in fit_params if p not in PARAMS]
    if unknown:
        raise InputError("calibrate", [f"--fit: {', '.join(unknown)} is not one of {', '.join(PARAMS)}"])
    if not data:
        raise InputError("calibrate", ["no turning strokes in the recordings (a turn step is needed)"])
    used = [s for s in data if s.used]
    if not any(s.kind == "expansion" for s in used):
        raise InputError("calibrate", ["no turning expansion with the castors swivelled: the shifts act only "
                                       "during expansion; record a turn of at least 2 cycles"])
    config = {k: float(getattr(geo, k)) for k in PARAMS}
    sides = tuple(sorted({s.side for s in used if s.kind == "expansion"}))
    bnd = bounds(geo)
    warnings: list[str] = []
    free = ["gain", *fit_params]
    # every asked-for shift stays free, the unseen ones too: holding one at its configured value would
    # let the others absorb that value's error (the fit moves along no unseen direction it need not)
    result = _run(geo, used, config, free, bnd)
    full = result
    if set(fit_params) != set(PARAMS):
        # what the data cannot see is judged with every shift free: holding some (--fit) hides an unseen
        # direction without showing it, the fitted ones taking on the held values' error
        start = {**config, **dict(zip(result.names, map(float, result.x), strict=True))}
        full = _run(geo, used, start, ["gain", *PARAMS], bnd, iterations=0)
    blind = [d for d in full.blind() if any(n in PARAMS for n in d)]
    unseen = {n for d in blind for n in d if n in fit_params}
    unseen_note = ""
    if unseen:
        warnings.append(_blind_message([{n: 1.0 for n in unseen}], sides))
        unseen_note = warnings[-1].split(": ", 1)[-1]
        if set(fit_params) != set(PARAMS):
            unseen_note += " (holding the others with --fit does not help: these would take on the held values' error)"
    model = dict(config)
    model.update({n: float(v) for n, v in zip(result.names, result.x, strict=True) if n in PARAMS})
    gain = float(result.x[result.names.index("gain")])
    sync = float(result.x[result.names.index("sync_s")])
    ci = result.intervals()
    refused = [b for b in result.at_bound() if (b in PARAMS and b not in unseen) or b == "gain"]
    for name in refused:
        lo, hi = bnd[name]
        warnings.append(f"{name} refused: it ended on its physical bound ({lo:.3f} .. {hi:.3f}), the data ask for "
                        f"more than the model allows; check x1_m/x2_m and spike_trail_m")
    held = [k for k in PARAMS if k not in fit_params]
    told = [k for k in fit_params if k not in unseen and k not in refused]
    if held and told:
        warnings.append(f"{', '.join(told)}: fitted with {', '.join(held)} held at the configured values "
                        f"(--fit); their intervals assume those")
    estimates: dict[str, Estimate] = {}
    for k in PARAMS:
        if k in unseen:
            estimates[k] = Estimate(math.nan, -math.inf, math.inf, False, unseen_note)
        elif k in refused:
            estimates[k] = Estimate(model[k], model[k], model[k], False,
                                    f"refused: on its physical bound {bnd[k][0]:.3f} .. {bnd[k][1]:.3f}")
        elif k in fit_params and not all(map(math.isfinite, ci[k])):
            estimates[k] = Estimate(math.nan, -math.inf, math.inf, False, "not determined: hardly more than one "
                                    "stroke carries it: record a longer turn (more cycles)")
        elif k in fit_params:
            lo, hi = ci[k]
            estimates[k] = Estimate(model[k], lo, hi, True)
        else:
            estimates[k] = Estimate(config[k], config[k], config[k], False,
                                    f"held at the configured {config[k]:.4f} (not asked for, --fit)")
    unseen_all = {n for d in result.blind() for n in d}
    nuisance = {n: Estimate(float(result.x[result.names.index(n)]), *ci[n], n not in unseen_all)
                for n in ("gain", "sync_s")}
    if abs(gain - 1.0) > 0.05:
        warnings.append(f"contraction gain {gain:.3f}: the contractions turn {abs(gain - 1):.0%} "
                        f"{'more' if gain > 1 else 'less'} than the design geometry says: check spike_trail_m, x2_m")
    if abs(sync) > SYNC_WARN_S:
        bound = " (its bound: more, and the fit cannot follow)" if "sync_s" in result.at_bound() else ""
        warnings.append(f"the IMU's headings and the slide's positions are {abs(sync) * 1000:.0f} ms apart "
                        f"(fitted){bound}: check that both devices are stamped on the same clock")
    checked = result.checked
    if not checked and told:
        warnings.append("intervals from the measurement noise alone: one stroke alone carries a shift, so the "
                        "strokes' spread about the model cannot be checked: record a longer turn (more cycles)")
    per = []
    for s in data:
        pr = predicted(geo, model, s, gain, sync=sync)
        per.append({"kind": s.kind, "side": "left" if s.side > 0 else "right", "used": s.used,
                    "measured_deg": round(s.dtheta[-1], 3), "model_deg": round(float(pr[-1]), 3)})
    points = sum(len(s.u) for s in used)
    params = {k: e.value for k, e in estimates.items() if e.fitted or k in held}
    return Fit(params, estimates, gain, result.rms, points, len(data), len(used), sides, warnings, per,
               nuisance, checked)


def _run(geo: RobotGeometry, data: list[StrokeData], config: dict[str, float], free: list[str],
         bnd: dict[str, tuple[float, float]], iterations: int = 100) -> fitting.Result:
    """One bounded fit of ``free``, the slide-to-IMU time offset and each recording's IMU drift, from
    ``config`` (which may hold start values for those too: "gain", "sync_s", "drift0" ...)."""
    meas_parts = [np.asarray(s.dtheta, float) for s in data]
    runs = sorted({s.run for s in data})
    names = [*free, "sync_s", *(f"drift{r}" for r in runs)]
    nf = len(free)

    def residuals(x: np.ndarray) -> np.ndarray:
        p = dict(config)
        p.update({n: float(v) for n, v in zip(free, x, strict=False)})
        gain = p.pop("gain", 1.0)
        sync = float(x[nf])
        drift = {r: float(v) for r, v in zip(runs, x[nf + 1:], strict=True)}
        # each stroke's curve starts from one noisy reference sample: its offset is free (profiled out)
        out = []
        for s, m in zip(data, meas_parts, strict=True):
            r = predicted(geo, p, s, gain, drift[s.run], sync=sync) - m
            out.append(r - r.mean())
        return np.concatenate(out)

    x0 = [config.get(n, 1.0 if n == "gain" else 0.0) for n in names]
    lower = [bnd[n][0] for n in free] + [-SYNC_MAX_S] + [-DRIFT_MAX] * len(runs)
    upper = [bnd[n][1] for n in free] + [SYNC_MAX_S] + [DRIFT_MAX] * len(runs)
    scale = [SCALE[n] for n in free] + [SCALE["sync_s"]] + [0.001] * len(runs)
    return fitting.fit(residuals, names, x0, lower, upper, scale, blocks=[len(s.u) for s in data],
                       iterations=iterations, profiled=len(data))


# ---- files ----------------------------------------------------------------------------------------
TOPICS = {"/slide/telemetry", "/imu/imu", "/stroke", "/pose", "/tool/state"}


FIXED = ("stroke_m", "spike_lateral_m", "spike_trail_m", "x1_m", "x2_m")  # what the turning model holds
FIXED_CASTORS = ("crosswise_gain", "trail_m", "reach_m")


def start_geometry(geo: RobotGeometry | None = None) -> RobotGeometry:
    """The geometry the fit starts from and holds what it does not fit: the one given, else the shipped
    default config's. Never a recording's attached config: a simulated recording's holds the
    simulator's own values, so a fit started there would report its starting point back."""
    if geo is not None:
        return geo
    from idrive.config import load_config

    return load_config(None).robot


def held_differences(geo: RobotGeometry, recorded: dict[str, Any], path: str) -> list[str]:
    """Where the recording's robot differs from the start's in what the fit holds (not the shifts it
    fits): the fit uses the start's, and says so, so a wrong start is not a silent one."""
    try:
        rec = RobotGeometry.model_validate(recorded.get("robot", {}))
    except ValueError:
        return []
    out = [f"{k} = {getattr(rec, k):g}" for k in FIXED if abs(getattr(rec, k) - getattr(geo, k)) > 1e-9]
    out += [f"castors.{k} = {getattr(rec.castors, k):g}" for k in FIXED_CASTORS
            if abs(getattr(rec.castors, k) - getattr(geo.castors, k)) > 1e-9]
    if not out:
        return []
    return [f"{path}: its robot had {', '.join(out)}, unlike the config the fit starts from, which it holds: "
            f"pass --config with this robot's config if the recording's is right"]


def _files(paths: list[str]) -> list[tuple[str, dict[str, Any], list[tuple[str, float, Any]]]]:
    """Each file's path, attached config and messages (the topics the fits use)."""
    from idrive.review.logs import read_messages

    out = []
    for path in paths:
        rec, messages = read_messages(path, TOPICS)
        cfg = rec.attachment_json("config.json")
        if not cfg:
            raise InputError(path, ["no config.json attachment: not an idrive recording"])
        out.append((path, cfg, messages))
    return out


def read(paths: list[str], geo: RobotGeometry | None = None) -> tuple[RobotGeometry, dict[str, Any],
                                                                      list[list[tuple[str, float, Any]]]]:
    """The geometry the fit starts from (``start_geometry``), the first file's attached config, and each
    file's messages."""
    files = _files(paths)
    return start_geometry(geo), files[0][1] if files else {}, [m for _p, _c, m in files]


def calibrate_files(paths: list[str], fit_params: tuple[str, ...] = PARAMS,
                    geo: RobotGeometry | None = None) -> Fit:
    """Fit the shifts over every turning stroke of every file."""
    geo, _config, runs = read(paths, geo)
    data: list[StrokeData] = []
    for i, messages in enumerate(runs):
        data += extract(messages, geo, i)
    return fit(geo, data, fit_params)


@dataclass
class Calibration:
    turn: Fit | None
    straight: calibrate_straight.StraightFit | None
    notes: list[str] = field(default_factory=list)  # what could not be fitted at all, and why


def calibrate_all(paths: list[str], fit_params: tuple[str, ...] = PARAMS, geo: RobotGeometry | None = None,
                  soil: calibrate_straight.HeldSoil | None = None) -> Calibration:
    """Whatever the recordings can tell: the turning model from their turns, slip and draft from their
    straight runs. An ``InputError`` only if they hold neither."""
    start = start_geometry(geo)
    files = _files(paths)
    notes = [n for path, cfg, _m in files for n in held_differences(start, cfg, path)]
    runs = [m for _p, _c, m in files]
    out = calibrate_runs(start, runs, fit_params, soil)
    if geo is None:
        from idrive.config import DEFAULT_CONFIG

        notes.insert(0, f"the fit starts from the shipped default config's [robot] ({DEFAULT_CONFIG.name}): "
                        f"--config ROBOT.toml starts it from this robot's")
    out.notes[:0] = notes
    return out


def calibrate_runs(geo: RobotGeometry, runs: list[list[tuple[str, float, Any]]], fit_params: tuple[str, ...] = PARAMS,
                   soil: calibrate_straight.HeldSoil | None = None) -> Calibration:
    """``calibrate_all`` on recordings already read (each run: its (topic, t, message) list)."""
    turns: list[StrokeData] = []
    straight: list[calibrate_straight.StraightStroke] = []
    returns: list[float] = []
    for i, messages in enumerate(runs):
        turns += extract(messages, geo, i)
        st, ret = calibrate_straight.extract(messages, geo)
        straight += st
        returns += ret
    out = Calibration(None, None)
    try:
        out.turn = fit(geo, turns, fit_params)
    except InputError as exc:
        out.notes += [f"turning: {e}" for e in exc.errors]
    if straight and returns:
        out.straight = calibrate_straight.fit(geo, straight, returns, soil)
    else:
        out.notes.append("slip and draft: no straight run with its expansions (spikes out) in the recordings: "
                         "record a straight run of 2 cycles or more")
    if out.turn is None and out.straight is None:
        raise InputError("calibrate", out.notes)
    return out

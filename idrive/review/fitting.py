"""Bounded least squares with the honesty a calibration needs: confidence intervals and identifiability.

``fit`` runs Levenberg-Marquardt inside physical bounds (a step that would leave them is clipped,
and a parameter that ends on its bound says so). ``Result`` then tells, from the Jacobian at the
optimum, which directions of parameter space the data do not see (singular values of the
scaled Jacobian: a combination of parameters that changes no residual), and gives each parameter
that the data do see a 95 % interval.

Why the interval is the wider of two, and not the plain least-squares one: the residuals come in
series (one heading curve per stroke) whose errors are not independent draws. Within a series the
samples share a short-range error (the slide position is interpolated between its samples); and
all samples of one series share whatever made that stroke differ from the model (where the
spike's tip sat in the soil, a hard patch, a gust of drift). The plain covariance sigma^2 (J'J)^-1
counts every sample as independent and is too small by the factor those correlations give. So
each parameter gets

- the white-noise interval: sigma^2 (J'J)^+, inflated by (1 + r) / (1 - r) for the lag-1
  autocorrelation r within series, with a normal quantile. It is what the measurement noise alone
  implies: a floor, which no correlation between samples can lower; and
- the cluster-robust interval over series (CR2, Bell and McCaffrey; Imbens and Kolesar 2016): the
  sandwich (J'J)^-1 (sum_g J_g' e_g e_g' J_g) (J'J)^-1 with each series' residuals e_g = (I -
  H_gg)^-1/2 r_g undone for the series' own pull on the fit, and a Student t quantile whose
  degrees of freedom are the effective number of series carrying the parameter (Kish's 1 / sum of
  squared shares of its information), less one. It assumes no model of how the errors within a
  stroke are correlated, only that strokes differ independently, and it is honest about how few
  strokes there are to show it (two turns of four cycles: six expansions carry the shifts, so
  t with about five degrees of freedom, 2.6, not 1.96). The plain sandwich (CR1) would shrink with
  so few series, the delete-one jackknife (CR3) overstates: CR2 is unbiased when the errors are
  white.

and the wider of the two. A profile likelihood would need the correlation model that CR2 does
without; a block bootstrap over strokes would refit hundreds of times, and with six strokes
carrying the shifts its resamples would often leave one side out entirely. Where a stroke alone
carries a direction (its leverage is 1: nothing else tells its error) the spread cannot be
checked: ``Result.checked`` is False and the interval is the white-noise one.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Residuals = Callable[[np.ndarray], np.ndarray]
IDENTIFIABLE_RCOND = 1e-4  # smallest / largest singular value of the scaled Jacobian below this: a blind direction
LEVEL = 0.95


def t_quantile(dof: float, p: float = 0.5 + LEVEL / 2) -> float:
    """Student's t quantile: exact for 1 and 2 degrees of freedom, else the Cornish-Fisher series
    (Abramowitz and Stegun 26.7.5), within 0.2 % from 3 on (numpy has no t distribution)."""
    if dof < 1:
        return math.inf
    z = statistics.NormalDist().inv_cdf(p)
    if dof < 1.5:
        return math.tan(math.pi * (p - 0.5))
    if dof < 2.5:
        return (2 * p - 1) * math.sqrt(2.0 / (4 * p * (1 - p)))
    n = dof
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / n + g2 / n**2 + g3 / n**3 + g4 / n**4


@dataclass
class Result:
    names: tuple[str, ...]
    x: np.ndarray
    residuals: np.ndarray
    jac: np.ndarray
    scale: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    blocks: Sequence[int] = ()  # lengths of the independent series the residuals come in (strokes)
    profiled: int = 0  # parameters the residual function solves for itself (each stroke's offset)

    @property
    def cost(self) -> float:
        return float(self.residuals @ self.residuals)

    @property
    def rms(self) -> float:
        return math.sqrt(self.cost / max(1, len(self.residuals)))

    def at_bound(self) -> list[str]:
        tol = 1e-9 + 1e-6 * self.scale
        return [n for n, v, lo, hi, t in zip(self.names, self.x, self.lower, self.upper, tol, strict=True)
                if v - lo <= t or hi - v <= t]

    def _seen(self) -> tuple[np.ndarray, np.ndarray]:
        """The scaled Jacobian's right singular vectors the data see, and their singular values."""
        js = self.jac * self.scale
        if js.size == 0:
            return np.zeros((len(self.names), 0)), np.zeros(0)
        _u, sv, vt = np.linalg.svd(js, full_matrices=False)
        keep = sv > IDENTIFIABLE_RCOND * sv[0] if sv[0] > 0 else np.zeros(len(sv), bool)
        return vt[keep].T, sv[keep]

    def blind(self) -> list[dict[str, float]]:
        """Directions the data cannot see: for each, the parameters' weights in it (largest first)."""
        js = self.jac * self.scale
        if js.size == 0:
            return []
        _u, sv, vt = np.linalg.svd(js, full_matrices=False)
        if sv[0] <= 0:
            return [dict(zip(self.names, [1.0] * len(self.names), strict=True))]
        out = []
        for s, v in zip(sv, vt, strict=True):
            if s / sv[0] < IDENTIFIABLE_RCOND:
                w = {n: round(float(a), 3) for n, a in zip(self.names, v, strict=True) if abs(a) > 0.05}
                out.append(dict(sorted(w.items(), key=lambda kv: -abs(kv[1]))))
        return out

    def _series(self) -> list[slice]:
        bounds = np.cumsum([0, *(list(self.blocks) or [len(self.residuals)])])
        return [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds) if b > a]

    def _inflation(self) -> float:
        """Variance inflation for residuals correlated along each series: (1 + r) / (1 - r), r the
        lag-1 autocorrelation within series."""
        num = den = 0.0
        for sl in self._series():
            seg = self.residuals[sl] - np.mean(self.residuals[sl])
            if len(seg) > 2:
                num += float(seg[1:] @ seg[:-1])
                den += float(seg @ seg)
        rho = max(0.0, min(0.99, num / den)) if den > 0 else 0.0
        return (1.0 + rho) / (1.0 - rho)

    def _pinv(self) -> np.ndarray:
        """(J'J)^+ on the directions the data see (the blind ones get no variance here: ``intervals``
        makes them infinite), in the parameters' own units."""
        v, sv = self._seen()
        inv_scaled = (v / sv**2) @ v.T
        return inv_scaled * np.outer(self.scale, self.scale)

    def covariance(self) -> np.ndarray:
        """The white-noise covariance: sigma^2 (J'J)^+, inflated for the correlation along a series.
        What the residual function profiles out (an offset per series) costs degrees of freedom too."""
        n, p = self.jac.shape
        dof = max(1, n - p - self.profiled)
        sigma2 = self.cost / dof * self._inflation()
        return sigma2 * self._pinv()

    def clustered(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The cluster-robust (CR2) variance of each parameter over the series, and the degrees of
        freedom it has for each (the effective number of series carrying it, less one). None when it
        cannot be had: fewer than three series, or one series alone carries a direction the others
        do not see (its leverage is 1: its residuals say nothing of its error)."""
        series = self._series()
        v, sv = self._seen()
        if len(series) < 3 or v.shape[1] == 0:
            return None
        js = (self.jac * self.scale) @ v  # the seen coordinates, where J'J = diag(sv^2)
        meat = np.zeros((len(sv), len(sv)))
        info = []
        for sl in series:
            jg, rg = js[sl], self.residuals[sl]
            m = jg / sv  # J_g A^-1/2: its singular values squared are the series' leverages
            u, lev_sqrt, _wt = np.linalg.svd(m, full_matrices=False)
            lev = lev_sqrt**2
            if lev.size and lev.max() > 1.0 - 1e-6:
                return None
            # (I - H_gg)^-1/2 r_g: undoes the shrinking of a series' residuals by its own pull on the fit
            adj = rg + u @ ((1.0 / np.sqrt(1.0 - lev) - 1.0) * (u.T @ rg))
            score = jg.T @ adj
            meat += np.outer(score, score)
            info.append(jg.T @ jg)
        back = v.T * self.scale[None, :]  # seen coordinates -> parameter units (x = scale * v @ c)
        rows = back.T / sv**2  # b_k = A^-1 a_k: how x_k follows J'r, in the seen coordinates
        var = np.einsum("ij,jk,ik->i", rows, meat, rows)
        # each series' share of each parameter's white-noise variance: b_k' A_g b_k / b_k' A b_k
        w = np.asarray([np.einsum("ij,jk,ik->i", rows, ag, rows) for ag in info])
        tot = w.sum(axis=0)
        frac = np.divide(w, tot, out=np.zeros_like(w), where=tot > 0)
        sq = np.sum(frac**2, axis=0)
        eff = np.divide(1.0, sq, out=np.ones_like(sq), where=sq > 0)
        return var, eff - 1.0

    @property
    def checked(self) -> bool:
        """Whether the intervals include the strokes' own spread (the cluster-robust variance could be had)."""
        return self.clustered() is not None

    def intervals(self) -> dict[str, tuple[float, float]]:
        """95 % interval per parameter (inf where the data do not determine it): the wider of the
        white-noise and the cluster-robust intervals (module docstring)."""
        cov = self.covariance()
        jk = self.clustered()
        blind = {n for d in self.blind() for n in d}
        n, p = self.jac.shape
        z = t_quantile(max(1, n - p - self.profiled))
        out = {}
        for k, name in enumerate(self.names):
            half = z * math.sqrt(max(0.0, float(cov[k, k])))
            if jk is not None and jk[0][k] > 0:  # (0: a parameter no series moves, blind below)
                var, dof = jk
                half = max(half, t_quantile(float(dof[k])) * math.sqrt(float(var[k])))
            if name in blind:
                half = math.inf
            out[name] = (float(self.x[k]) - half, float(self.x[k]) + half)
        return out


def fit(residuals: Residuals, names: Sequence[str], x0: Sequence[float], lower: Sequence[float],
        upper: Sequence[float], scale: Sequence[float], blocks: Sequence[int] = (), iterations: int = 100,
        profiled: int = 0) -> Result:
    """Levenberg-Marquardt within [lower, upper]; forward-difference Jacobian with step scale x 1e-5."""
    x = np.clip(np.asarray(x0, float), lower, upper)
    lo, hi, sc = np.asarray(lower, float), np.asarray(upper, float), np.asarray(scale, float)

    def jacobian(x: np.ndarray, r: np.ndarray) -> np.ndarray:
        cols = []
        for k in range(len(x)):
            h = sc[k] * 1e-5
            step = h if x[k] + h <= hi[k] else -h
            xk = x.copy()
            xk[k] += step
            cols.append((residuals(xk) - r) / step)
        return np.column_stack(cols) if cols else np.zeros((len(r), 0))

    r = residuals(x)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(iterations):
        jac = jacobian(x, r)
        js = jac * sc
        a = js.T @ js
        g = js.T @ r
        step = -np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-12), g) * sc
        trial = np.clip(x + step, lo, hi)
        rt = residuals(trial)
        new = float(rt @ rt) if np.all(np.isfinite(rt)) else math.inf
        if new < cost:
            done = cost - new < 1e-12 * max(cost, 1e-300)
            x, r, cost, lam = trial, rt, new, lam / 3
            if done:
                break
        else:
            lam *= 10
            if lam > 1e10:
                break
    return Result(tuple(names), x, r, jacobian(x, r), sc, lo, hi, blocks, profiled)

"""Bounded least squares with the honesty a calibration needs: confidence intervals and identifiability.

``fit`` runs Levenberg-Marquardt inside physical bounds (a step that would leave them is clipped,
and a parameter that ends on its bound says so). ``Result`` then tells, from the Jacobian at the
optimum, which directions of parameter space the data do not see (singular values of the
scaled Jacobian: a combination of parameters that changes no residual), and gives each parameter
a 95 % interval from the residuals, widened for their correlation along a stroke (consecutive
samples of one heading curve are not independent draws).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Residuals = Callable[[np.ndarray], np.ndarray]
IDENTIFIABLE_RCOND = 1e-4  # smallest / largest singular value of the scaled Jacobian below this: a blind direction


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

    def _inflation(self) -> float:
        """Variance inflation for residuals correlated along each series: (1 + r) / (1 - r), r the
        lag-1 autocorrelation within series."""
        r = self.residuals
        blocks = list(self.blocks) or [len(r)]
        num = den = 0.0
        i = 0
        for n in blocks:
            seg = r[i:i + n] - np.mean(r[i:i + n]) if n else r[i:i]
            i += n
            if n > 2:
                num += float(seg[1:] @ seg[:-1])
                den += float(seg @ seg)
        rho = max(0.0, min(0.99, num / den)) if den > 0 else 0.0
        return (1.0 + rho) / (1.0 - rho)

    def covariance(self) -> np.ndarray:
        n, p = self.jac.shape
        dof = max(1, n - p)
        sigma2 = self.cost / dof * self._inflation()
        return sigma2 * np.linalg.pinv(self.jac.T @ self.jac)

    def intervals(self, z: float = 1.96) -> dict[str, tuple[float, float]]:
        """95 % interval per parameter (inf where the data do not determine it)."""
        cov = self.covariance()
        blind = {n for d in self.blind() for n in d}
        out = {}
        for k, name in enumerate(self.names):
            half = z * math.sqrt(max(0.0, float(cov[k, k])))
            if name in blind:
                half = math.inf
            out[name] = (float(self.x[k]) - half, float(self.x[k]) + half)
        return out


def fit(residuals: Residuals, names: Sequence[str], x0: Sequence[float], lower: Sequence[float],
        upper: Sequence[float], scale: Sequence[float], blocks: Sequence[int] = (), iterations: int = 100) -> Result:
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
    return Result(tuple(names), x, r, jacobian(x, r), sc, lo, hi, blocks)

"""Covariance bookkeeping of ``hdtf3d.fitting.kalman``: the 2x2 Riccati recursion per noise class.

For the constant-velocity model of ``kalman`` the covariances, gains and step matrices depend on
the frame pattern (valid / gated / dt) only, never on the data, so they are computed once per
distinct situation in Python scalars and shared by every frame and dimension that meets it.
"""

from __future__ import annotations

import numpy as np

VELOCITY_PRIOR_S = 1.0  # initial velocity variance: q times this (one second of process noise)

_Cov = list[tuple[float, float, float]]


def _converged(a: _Cov, b: _Cov, rtol: float = 1e-13) -> bool:
    """Two covariances agree to ``rtol`` (the Riccati recursion reached its fixed point in float64)."""
    pairs = (xy for pa, pb in zip(a, b, strict=True) for xy in zip(pa, pb, strict=True))
    return all(abs(x - y) <= rtol * abs(y) for x, y in pairs)


def _predict_cov(cov: _Cov, qs: list[float], dt: float) -> _Cov:
    """``A P A^T + Q(dt)`` per class, P as (P00, P01, P11)."""
    dt2, dt3 = dt * dt, dt * dt * dt
    return [(p00 + dt * (2.0 * p01 + dt * p11) + q * dt3 / 3.0, p01 + dt * p11 + q * dt2 / 2.0, p11 + q * dt)
            for (p00, p01, p11), q in zip(cov, qs, strict=True)]


class RiccatiSteps:
    """Memoised covariance steps of one segment: the covariances depend on the frame pattern only.

    A state is an int naming a filtered covariance; ``step(s, dt, valid)`` gives the state after one
    frame, computed once per distinct ``(s, dt, valid)`` (a gap after steady state replays the same
    few dozen states every time). A valid step whose covariance matches its input to float
    tolerance is a fixed point: it maps onto itself for any dt within 1e-12 relative (the Riccati
    recursion converged), and a fixed point reached again (after a gap) is merged with the first.
    Per state: predicted and filtered covariance (C, 3) as [P00, P01, P11], the step matrix
    (C, 3, 3) ``[nu_k, x_k, v_k] = M [x_{k-1}, v_{k-1}, z_k]`` (nu: the innovation) and
    1 / innovation variance (C,).
    """

    def __init__(self, qs: list[float], rs: list[float]) -> None:
        self.qs, self.rs = qs, rs
        nc = len(qs)
        init = [(rs[c], 0.0, qs[c] * VELOCITY_PRIOR_S) for c in range(nc)]
        self.pred: list[_Cov] = [init]
        self.cov: list[_Cov] = [init]
        eye = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
        self.mat: list[list[tuple[tuple[float, float, float], ...]]] = [[eye] * nc]
        self.sinv: list[list[float]] = [[0.0] * nc]
        self.memo: dict[tuple[int, float, bool], int] = {}  # (state, dt, valid) -> next state
        self._fixed: dict[int, float] = {}
        self._arrays: tuple[np.ndarray, ...] = ()

    def step(self, s: int, dt: float, valid: bool) -> int:
        """The state after one frame of spacing ``dt`` from state ``s``, with or without its measurement."""
        if valid:
            fdt = self._fixed.get(s)
            if fdt is not None and abs(fdt - dt) <= 1e-12 * dt:
                return s
        key = (s, dt, valid)
        t = self.memo.get(key)
        if t is not None:
            return t
        cov = self.cov[s]
        pred = _predict_cov(cov, self.qs, dt)
        if valid:
            ss = [p[0] + r for p, r in zip(pred, self.rs, strict=True)]
            gains = [(p[0] / v, p[1] / v) for p, v in zip(pred, ss, strict=True)]
            self.mat.append([((-1.0, -dt, 1.0), (1.0 - k0, dt * (1.0 - k0), k0), (-k1, 1.0 - k1 * dt, k1))
                             for k0, k1 in gains])
            self.sinv.append([1.0 / v for v in ss])
            new = [((1.0 - k0) * p00, (1.0 - k0) * p01, p11 - k1 * p01)
                   for (p00, p01, p11), (k0, k1) in zip(pred, gains, strict=True)]
        else:
            self.mat.append([((-1.0, -dt, 1.0), (1.0, dt, 0.0), (0.0, 1.0, 0.0))] * len(self.qs))
            self.sinv.append([0.0] * len(self.qs))
            new = pred
        fixed = valid and _converged(cov, new)
        if fixed:  # the same fixed point reached again (after a gap): one state for all
            for f, fdt in self._fixed.items():
                if abs(fdt - dt) <= 1e-12 * dt and _converged(self.cov[f], new):
                    self.mat.pop()
                    self.sinv.pop()
                    self.memo[key] = f
                    return f
        self.pred.append(pred)
        self.cov.append(new)
        t = len(self.cov) - 1
        self.memo[key] = t
        if fixed:
            self._fixed[t] = dt
            self.memo[(t, dt, True)] = t
        return t

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(pred (S, C, 3), cov (S, C, 3), mat (S, C, 3, 3), sinv (S, C)) of the states so far."""
        have = self._arrays[0].shape[0] if self._arrays else 0
        if have < len(self.cov):
            lists = (self.pred, self.cov, self.mat, self.sinv)
            parts = [np.asarray(x[have:], dtype=np.float64) for x in lists]
            self._arrays = tuple(parts) if not have else tuple(
                np.concatenate([old, part]) for old, part in zip(self._arrays, parts, strict=True))
        return self._arrays

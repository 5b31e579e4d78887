"""Lip-sync measures: correlation of predicted and reference mouth opening at lags of a few frames.

A clip's predicted opening p (N,) and a reference r (N,) (the tracked mesh's, or the detected
landmarks') with a validity mask (N,): ``r(k)`` is the Pearson correlation of the pairs ``(p[t + k], r[t])``
over the frames t where both are valid, for k in ``-max_lag .. max_lag`` (clip frames). k > 0 means the
prediction is *late* (its frame t + k matches the reference at t); a model in sync peaks at k = 0.

Over clips, each lag's r is the mean of the clips' r at that lag weighted by the pairs they have (clips
where it is undefined, a constant series, are left out); the best lag is the argmax of that curve.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hdtf3d.train.metrics import pearson_r

MAX_LAG = 5  #: lags -5..5 frames (0.2 s at 25 fps)


def lag_curve(pred: np.ndarray, ref: np.ndarray, valid: np.ndarray,
              max_lag: int = MAX_LAG) -> tuple[np.ndarray, np.ndarray]:
    """pred, ref (N,) float, valid (N,) bool -> (r (2L+1,) with NaN where undefined, pairs (2L+1,))."""
    p, q, ok = np.asarray(pred, np.float64), np.asarray(ref, np.float64), np.asarray(valid, bool)
    n = len(p)
    rs, pairs = np.full(2 * max_lag + 1, np.nan), np.zeros(2 * max_lag + 1, np.int64)
    for i, k in enumerate(range(-max_lag, max_lag + 1)):
        t = np.arange(max(0, -k), min(n, n - k))
        keep = ok[t] & ok[t + k]
        pairs[i] = int(keep.sum())
        if pairs[i] >= 3:
            rs[i] = pearson_r(p[t + k][keep], q[t][keep])
    return rs, pairs


def summarise(curves: list[tuple[np.ndarray, np.ndarray]], max_lag: int = MAX_LAG) -> dict[str, Any]:
    """Per-clip (r, pairs) curves -> ``r_lag0``, ``best_lag``, ``r_best``, ``r_by_lag`` (None: undefined)."""
    lags = list(range(-max_lag, max_lag + 1))
    overall: list[float | None] = []
    for i in range(len(lags)):
        vals = [(r[i], w[i]) for r, w in curves if np.isfinite(r[i]) and w[i] > 0]
        mean = float(np.average([v for v, _ in vals], weights=[w for _, w in vals])) if vals else None
        overall.append(mean)
    defined = [(v, k) for v, k in zip(overall, lags, strict=True) if v is not None]
    best = max(defined) if defined else None
    return {"r_lag0": overall[max_lag], "best_lag": best[1] if best else None,
            "r_best": best[0] if best else None,
            "r_by_lag": {str(k): None if v is None else round(v, 4)
                         for k, v in zip(lags, overall, strict=True)}}

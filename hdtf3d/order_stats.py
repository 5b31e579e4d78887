"""Median, percentile and distinct values of a 1-D sample, as numpy's, without importing ``numpy.ma``.

``np.median``, ``np.percentile`` and ``np.unique`` import ``numpy.ma`` on their first call (they ask
whether the input is a masked array). That import is 10-20 ms, a twentieth of a 1-frame ``hdtf3d track``
(issue 25; a longer clip still imports it elsewhere, a small part of its run). The per-clip summaries
written into every shard (residual median and 95th percentile, lip errors, the face width) call these
once a clip, so they use this module instead.

The values are bit-identical to numpy's defaults (``method="linear"``), for float32 and float64 (tested
against numpy on random samples): the same order statistics, numpy's mean of the two middle values for
an even count, and numpy's interpolation rule (``a + (b - a) g``, or ``b - (b - a)(1 - g)`` from
``g >= 0.5``). A sample containing NaN gives NaN, as numpy's does.
"""

from __future__ import annotations

import math

import numpy as np


def distinct(x: np.ndarray) -> np.ndarray:
    """``np.unique(x)`` of a 1-D integer array ``x (N,)``: its distinct values, sorted (N may be 0)."""
    s = np.sort(np.asarray(x).reshape(-1))
    return s[np.diff(s, prepend=s[:1] - 1) > 0] if s.size else s


def _sorted_sample(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 1 or a.size == 0 or a.dtype.kind != "f":
        raise ValueError(f"expected a non-empty 1-D float sample, got shape {a.shape} dtype {a.dtype}")
    return np.sort(a)  # NaN sorts last


def median(x: np.ndarray) -> float:
    """``float(np.median(x))`` of a non-empty 1-D float sample ``x (N,)``."""
    s = _sorted_sample(x)
    if math.isnan(s[-1]):
        return math.nan
    half = s.size // 2
    middle = s[half : half + 1] if s.size % 2 else s[half - 1 : half + 1]
    return float(np.mean(middle))  # numpy's median: the mean of the middle one or two, in x's dtype


def percentile(x: np.ndarray, q: float) -> float:
    """``float(np.percentile(x, q))`` (linear interpolation) of a non-empty 1-D float sample ``x (N,)``,
    ``q`` in [0, 100]."""
    if not 0 <= q <= 100:
        raise ValueError(f"percentile q must lie in [0, 100], got {q}")
    s = _sorted_sample(x)
    if math.isnan(s[-1]):
        return math.nan
    n = s.size
    virtual = (n - 1) * (q / 100)
    if virtual >= n - 1:
        return float(s[-1])
    lo = math.floor(virtual)
    gamma = virtual - lo  # a Python float, as numpy's for a scalar q: weights cast to x's dtype after
    a, b = s[lo], s[lo + 1]
    diff = b - a
    cast = s.dtype.type
    return float(b - diff * cast(1 - gamma) if gamma >= 0.5 else a + diff * cast(gamma))

"""Per-clip identity (shape beta, albedo alpha, light l) from per-frame encoder estimates.

The shard keeps the per-frame estimates in their columns and this robust clip value in the
metadata (``identity``); the clip value is the one to use as the subject's identity.
"""

from __future__ import annotations

import numpy as np

from hdtf3d.errors import NoFaceError
from hdtf3d.fitting.config import IdentityConfig


def clip_identity(values: np.ndarray, valid: np.ndarray, weights: np.ndarray | None = None,
                  config: IdentityConfig | None = None) -> np.ndarray:
    """Robust clip value ``(D,)``: per-dimension (weighted) median over the confident frames.

    values: (N, D) per-frame estimates; valid: (N,) frames with a usable estimate; weights: (N,)
    per-frame confidence (e.g. landmark confidence) or None (all 1). Frames with weight below
    ``config.min_weight`` or a non-finite value are not used. Raises ``NoFaceError`` when no frame
    is left.
    """
    config = config or IdentityConfig()
    values = np.asarray(values, np.float64)
    n = values.shape[0]
    w = np.ones(n) if weights is None else np.asarray(weights, np.float64).reshape(n)
    keep = (np.asarray(valid, bool).reshape(n) & np.all(np.isfinite(values), axis=1)
            & np.isfinite(w) & (w >= config.min_weight) & (w > 0))
    if not keep.any():
        raise NoFaceError(None, "no confident frame to estimate the clip identity from")
    return weighted_median(values[keep], w[keep])


def weighted_median(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per-column weighted median of ``values (N, D)`` with positive ``weights (N,)``, ``(D,)``.

    The mid-point of the lower and upper weighted medians (values where the cumulative weight
    reaches / passes half the total): the ordinary median for equal weights.
    """
    order = np.argsort(values, axis=0, kind="stable")
    sorted_vals = np.take_along_axis(values, order, axis=0)
    cum = np.cumsum(weights[order], axis=0)
    half = 0.5 * cum[-1]
    lower = np.argmax(cum >= half[None, :] - 1e-12 * cum[-1], axis=0)
    upper = np.argmax(cum > half[None, :] + 1e-12 * cum[-1], axis=0)
    cols = np.arange(values.shape[1])
    return 0.5 * (sorted_vals[lower, cols] + sorted_vals[upper, cols])

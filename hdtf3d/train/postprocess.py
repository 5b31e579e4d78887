"""Post-processing of the network's output for unseen speakers: temporal smoothing and shrinkage.

An offset model (``target = "offset"``) predicts each frame's psi/jaw *deviation* from its style's mean.
For a speaker it never saw, that deviation is noisier and larger than the speaker's true motion (the
velocity error exceeds a still prediction's). Two corrections, applied to the deviation on the model's
25 fps grid before the style's offset is added (:func:`hdtf3d.train.inference.predict_at`):

- ``smooth_frames`` = sigma: a Gaussian filter over time (sigma in model frames, kernel radius
  ceil(3 sigma), edges repeated); 0 = off;
- ``shrink`` = s: the deviation times s (0 = the style's mean held still, 1 = unchanged).

Both are fitted by ``hdtf3d calibrate`` (:mod:`hdtf3d.train.calibrate`) on the checkpoint's held-out
*training* speakers (``train --val-speakers K``), never on test speakers, and stored in the checkpoint
under ``postprocess``; ``evaluate`` and ``animate`` then apply them. A checkpoint without the key (every
checkpoint ``train`` writes) is used unchanged. Absolute models (``--preset paper``) take no shrinkage.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

STATE_KEY = "postprocess"


@dataclass(frozen=True)
class PostProcess:
    """Smoothing sigma (model frames, >= 0) and shrink factor (0..1) of the predicted deviation."""

    smooth_frames: float = 0.0
    shrink: float = 1.0

    def __post_init__(self) -> None:
        if not (self.smooth_frames >= 0 and 0 <= self.shrink <= 1):
            raise ValueError(f"post-processing needs smooth_frames >= 0 and 0 <= shrink <= 1, got {self}")

    @property
    def identity(self) -> bool:
        return self.smooth_frames == 0 and self.shrink == 1

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> PostProcess:
        """The checkpoint's post-processing (identity when it has none)."""
        d = state.get(STATE_KEY)
        return cls() if d is None else cls(float(d["smooth_frames"]), float(d["shrink"]))


def gaussian_smooth(values: np.ndarray, sigma: float) -> np.ndarray:
    """(N, D) rows -> (N, D) float64, Gaussian-filtered over N (edges repeated); sigma 0: a copy."""
    x = np.asarray(values, np.float64)
    if sigma <= 0 or len(x) < 2:
        return x.copy()
    radius = math.ceil(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    k /= k.sum()
    padded = np.concatenate([np.repeat(x[:1], radius, 0), x, np.repeat(x[-1:], radius, 0)])
    out = np.zeros_like(x)
    for i, w in enumerate(k):
        out += w * padded[i:i + len(x)]
    return out


def apply(deviation: np.ndarray, post: PostProcess) -> np.ndarray:
    """(N, D) predicted deviation from the style's mean -> smoothed and shrunk (N, D) float32."""
    if post.identity:
        return np.asarray(deviation, np.float32)
    return (post.shrink * gaussian_smooth(deviation, post.smooth_frames)).astype(np.float32)

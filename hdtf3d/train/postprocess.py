"""Post-processing of the network's output for unseen speakers: temporal smoothing and shrinkage.

An offset model (``target = "offset"``) predicts each frame's psi/jaw *deviation* from its style's mean.
For a speaker it never saw, that deviation is noisier and larger than the speaker's true motion (the
velocity error exceeds a still prediction's). Two corrections, applied to the deviation on the model's
25 fps grid before the style's offset is added (:func:`hdtf3d.train.inference.predict_at`):

- ``smooth_frames`` = sigma: a Gaussian filter over time (sigma in model frames, kernel radius
  ceil(3 sigma), edges repeated); 0 = off;
- ``shrink`` = s: the deviation times s (0 = the style's mean held still, 1 = unchanged);
- ``advance_frames`` = k: frame t takes the network's frame t + k (model frames; the last frame is
  repeated past the end), so a network that is late by k frames (its opening correlates best with
  the tracked one k frames earlier, ``evaluate``'s ``best_lag`` > 0) is put back in sync. Applied first.

Both are fitted by ``hdtf3d calibrate`` (:mod:`hdtf3d.train.calibrate`) on the checkpoint's held-out
*training* speakers (``train --val-speakers K``), never on test speakers, and stored in the checkpoint
under ``postprocess``; ``evaluate`` and ``animate`` then apply them. A checkpoint without the key (every
checkpoint ``train`` writes) is used unchanged. Absolute models (``--preset paper``) take no shrinkage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

STATE_KEY = "postprocess"


@dataclass(frozen=True)
class PostProcess:
    """Smoothing sigma (model frames, >= 0), shrink factor (0..1) and advance (model frames, may be < 0)
    of the predicted deviation."""

    smooth_frames: float = 0.0
    shrink: float = 1.0
    advance_frames: int = 0

    def __post_init__(self) -> None:
        if not (self.smooth_frames >= 0 and 0 <= self.shrink <= 1):
            raise ValueError(f"post-processing needs smooth_frames >= 0 and 0 <= shrink <= 1, got {self}")

    @property
    def identity(self) -> bool:
        return self.smooth_frames == 0 and self.shrink == 1 and self.advance_frames == 0

    def to_dict(self) -> dict[str, float | int]:
        return {"smooth_frames": float(self.smooth_frames), "shrink": float(self.shrink),
                "advance_frames": int(self.advance_frames)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> PostProcess:
        """The checkpoint's post-processing (identity when it has none)."""
        d = state.get(STATE_KEY)
        if d is None:
            return cls()
        return cls(float(d["smooth_frames"]), float(d["shrink"]), int(d.get("advance_frames", 0)))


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


def advance(values: np.ndarray, k: int) -> np.ndarray:
    """(N, D) -> (N, D): row t is row t + k (clipped to 0..N-1: the first/last row repeated)."""
    x = np.asarray(values)
    return x[np.clip(np.arange(len(x)) + k, 0, len(x) - 1)] if k and len(x) else x.copy()


def apply(deviation: np.ndarray, post: PostProcess) -> np.ndarray:
    """(N, D) predicted deviation from the style's mean -> advanced, smoothed, shrunk (N, D) float32."""
    if post.identity:
        return np.asarray(deviation, np.float32)
    moved = advance(deviation, post.advance_frames)
    return (post.shrink * gaussian_smooth(moved, post.smooth_frames)).astype(np.float32)

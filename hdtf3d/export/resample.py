"""Resample a clip's per-frame parameters to a constant frame rate, and split it at unusable frames.

Output frame ``k`` of a segment sits at ``t0 + k / fps`` (``t0``: the segment's first timestamp), so
frame ``k`` covers the audio ``[k / fps, (k + 1) / fps)`` of the segment's wav: the wav cut at
``[t0, t0 + M / fps)`` with ``M = round(duration * fps)`` frames stays in sync for any target fps.
The segment's duration is its last timestamp + 1 / source fps - t0 (the span of its frames, as the
shard's wav is fitted to it).

Values at an output time are interpolated between the two source frames around it (VFR-safe: by
timestamp, never by index): rotations (axis-angle) by spherical linear interpolation on SO(3)
(``R_a · exp(w · log(R_a⁻¹ R_b))``, i.e. Slerp), everything else linearly; flags combine the two
neighbours (``any``: interpolated / low_confidence, ``all``: face_found / fit_ok). An output time
within ``SNAP_S`` of a source frame takes that frame's values unchanged (native fps is a copy). Times
past the last source frame hold it (at most one source frame interval).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

SNAP_S = 1e-6  #: output times this close to a source timestamp copy that frame


def usable_runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[start, stop)`` of True in ``ok`` (N,) bool, in order."""
    padded = np.concatenate([[False], np.asarray(ok, bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def frame_count(duration_s: float, fps: float) -> int:
    """Frames of a segment of ``duration_s`` at ``fps``: round(duration · fps), at least 1."""
    return max(1, int(round(duration_s * fps)))


@dataclass(frozen=True)
class Resampler:
    """Interpolation weights from source timestamps (n,) ascending to output times (m,).

    left (m,) int: index of the source frame at or before each output time; right (m,) int: the next
    one (= left at the end); weight (m,) float64 in [0, 1): the share of ``right``.
    """

    left: np.ndarray
    right: np.ndarray
    weight: np.ndarray

    @classmethod
    def between(cls, source_s: np.ndarray, target_s: np.ndarray) -> Resampler:
        src, tgt = np.asarray(source_s, np.float64), np.asarray(target_s, np.float64)
        if src.ndim != 1 or src.size == 0 or np.any(np.diff(src) <= 0):
            raise ValueError("source times must be a non-empty strictly increasing (n,) array")
        left = np.clip(np.searchsorted(src, tgt + SNAP_S, side="right") - 1, 0, src.size - 1)
        right = np.minimum(left + 1, src.size - 1)
        span = src[right] - src[left]
        weight = np.where(span > 0, (tgt - src[left]) / np.where(span > 0, span, 1.0), 0.0)
        weight = np.clip(weight, 0.0, 1.0)
        weight[np.abs(tgt - src[left]) <= SNAP_S] = 0.0
        return cls(left=left, right=right, weight=weight)

    def linear(self, values: np.ndarray) -> np.ndarray:
        """(n, ...) -> (m, ...) in the input dtype, linear between the neighbours."""
        v = np.asarray(values)
        w = self.weight.reshape(-1, *([1] * (v.ndim - 1)))
        a, b = v[self.left].astype(np.float64), v[self.right].astype(np.float64)
        out = np.where(w > 0, a + w * (b - a), a)
        return out.astype(v.dtype)

    def rotations(self, rotvec: np.ndarray) -> np.ndarray:
        """Axis-angle (n, 3) -> (m, 3) by Slerp between the neighbours (exact copies where weight 0)."""
        r = np.asarray(rotvec)
        out = r[self.left].astype(np.float64)
        move = self.weight > 0
        if move.any():
            ra = Rotation.from_rotvec(r[self.left[move]].astype(np.float64))
            rb = Rotation.from_rotvec(r[self.right[move]].astype(np.float64))
            step = (ra.inv() * rb).as_rotvec() * self.weight[move, None]
            out[move] = (ra * Rotation.from_rotvec(step)).as_rotvec()
        return out.astype(r.dtype)

    def any_of(self, flags: np.ndarray) -> np.ndarray:
        """(n,) bool -> (m,): either neighbour that contributes is set."""
        f = np.asarray(flags, bool)
        return f[self.left] | (f[self.right] & (self.weight > 0))

    def all_of(self, flags: np.ndarray) -> np.ndarray:
        """(n,) bool -> (m,): every neighbour that contributes is set."""
        f = np.asarray(flags, bool)
        return f[self.left] & (f[self.right] | (self.weight == 0))

"""Lip-sync measures: correlation of predicted and reference mouth opening at lags of a few frames.

A clip's predicted opening p (N,) and a reference r (N,) (the tracked mesh's, or the detected
landmarks') with a validity mask (N,): ``r(k)`` is the Pearson correlation of the pairs ``(p[t + k], r[t])``
over the frames t where both are valid, for k in ``-max_lag .. max_lag`` (clip frames). k > 0 means the
prediction is *late* (its frame t + k matches the reference at t); a model in sync peaks at k = 0.

Over clips, each lag's r is the mean of the clips' r at that lag weighted by the pairs they have (clips
where it is undefined, a constant series, are left out); the best lag is the argmax of that curve.

A clip whose face does not articulate (a closed mouth over a voice-over or music: the detected inner-lip
opening moves less than :data:`MIN_ARTICULATION` of the face box between its 10th and 90th percentile)
has no lip sync to measure: its r correlates the prediction with landmark jitter, and its audio is not the
face's speech. :func:`articulation` measures that spread (:func:`detected_articulation` from a clip's
detected landmarks); ``evaluate`` reports such a clip's r but leaves it out of the overall r and lists
it, and training leaves the clip out (``ShardWindows(drop_still_mouth=True)``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hdtf3d.face_model.landmarks import MP_INNER_LIP_LOWER, MP_INNER_LIP_UPPER
from hdtf3d.train.metrics import pearson_r

MAX_LAG = 5  #: lags -5..5 frames (0.2 s at 25 fps)
#: the least detected-opening spread (p90 - p10, face-box units) of a clip whose lip sync is scored:
#: 0.4 % of the face box, ~1 mm; MediaPipe's jitter on a closed mouth is ~0.1 %, speech opens it 1-8 %
MIN_ARTICULATION = 0.004
MIN_ARTICULATION_FRAMES = 2 * MAX_LAG + 1  #: fewer detected frames: the spread is not measured (None)


def articulation(detected_open: np.ndarray, valid: np.ndarray) -> float | None:
    """Detected inner-lip opening (N,) face-box units, validity (N,) -> its p90 - p10 (None: too few
    valid frames to tell)."""
    x = np.asarray(detected_open, np.float64)[np.asarray(valid, bool)]
    if len(x) < MIN_ARTICULATION_FRAMES:
        return None
    lo, hi = np.percentile(x, [10, 90])
    return float(hi - lo)


def detected_articulation(landmarks_px: np.ndarray, box_xyxy: np.ndarray, found: np.ndarray) -> float | None:
    """A clip's MediaPipe landmarks (N, 478, 2) px, detection boxes (N, 4) xyxy and face flags (N,) ->
    the :func:`articulation` of its detected inner-lip opening (the mean distance of the paired inner
    upper/lower lip points, corners left out, over the box's longer side) on the frames with a face.
    The detected landmarks only: the face model and the tracker's fit play no part."""
    upper, lower = list(MP_INNER_LIP_UPPER[1:-1]), list(MP_INNER_LIP_LOWER[1:-1])
    pts = np.asarray(landmarks_px)
    up, lo = pts[:, upper].astype(np.float64), pts[:, lower].astype(np.float64)  # 2 x 9 of the 478 points
    box = np.asarray(box_xyxy, np.float64)
    opening = np.linalg.norm(up - lo, axis=-1).mean(-1)
    side = np.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        value = opening / side
    ok = np.asarray(found, bool) & np.isfinite(value) & np.isfinite(side) & (np.nan_to_num(side) > 0)
    return articulation(value, ok)


def articulates(spread: float | None) -> bool:
    """Whether a clip with that :func:`articulation` has lip sync to score (unknown spread: yes)."""
    return spread is None or spread >= MIN_ARTICULATION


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

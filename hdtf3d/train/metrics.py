"""The paper's evaluation metrics (§4.2), as pure numpy functions.

All take vertex sequences of one window ``(T, K, 3)`` (K lip vertices for LDE/LVE, all V vertices for
EDE/EVE), predicted first, ground truth second, and follow equations 17-18 literally:

- distance error (LDE, EDE): ``1/T * sum_t ||v~_t - v_t||_2`` where ``v_t`` is the frame's (K, 3) vertex
  set flattened to one vector (the L2 norm of the whole frame, not a mean over vertices);
- velocity error (LVE, EVE): ``1/(T-1) * ||(V~[2:T] - V~[1:T-1]) - (V[2:T] - V[1:T-1])||_2``, one L2 norm of
  the whole (T-1, K, 3) velocity difference of the window divided by T-1.

Second reading (``*_mm``, easier to picture): the mean over frames and vertices of the per-vertex
Euclidean distance (distance errors) or of the per-vertex velocity difference per frame (velocity
errors), in millimetres. The paper's reading grows with the number of vertices (sqrt(K)); this one does
not.

The paper fixes T = 12 at test time, so ``evaluate`` cuts each test clip into windows of the model's T
and averages the per-window values (for the distance errors this equals the mean over all frames).
"""

from __future__ import annotations

import numpy as np


def _check(pred: np.ndarray, gt: np.ndarray, min_frames: int) -> None:
    if pred.shape != gt.shape or pred.ndim != 3 or pred.shape[-1] != 3:
        raise ValueError(f"expected two (T, K, 3) arrays of equal shape, got {pred.shape} and {gt.shape}")
    if pred.shape[0] < min_frames:
        raise ValueError(f"need at least {min_frames} frames, got {pred.shape[0]}")


def distance_error(pred: np.ndarray, gt: np.ndarray) -> float:
    """pred, gt: (T, K, 3) -> mean over frames of the per-frame L2 norm of the vertex difference (eq. 17)."""
    _check(pred, gt, 1)
    diff = (np.asarray(pred, np.float64) - np.asarray(gt, np.float64)).reshape(pred.shape[0], -1)
    return float(np.linalg.norm(diff, axis=1).mean())


def velocity_error(pred: np.ndarray, gt: np.ndarray) -> float:
    """pred, gt: (T, K, 3) -> L2 norm of the velocity difference over the window divided by T-1 (eq. 18)."""
    _check(pred, gt, 2)
    p, g = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    dv = np.diff(p, axis=0) - np.diff(g, axis=0)
    return float(np.linalg.norm(dv.ravel()) / (p.shape[0] - 1))


def mean_vertex_distance(pred: np.ndarray, gt: np.ndarray) -> float:
    """pred, gt: (T, K, 3) -> mean over frames and vertices of ||v~ - v||_2 (same unit as the input)."""
    _check(pred, gt, 1)
    return float(np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(gt, np.float64), axis=-1).mean())


def mean_vertex_velocity_error(pred: np.ndarray, gt: np.ndarray) -> float:
    """pred, gt: (T, K, 3) -> mean over frame pairs and vertices of ||dv~ - dv||_2 (unit per frame)."""
    _check(pred, gt, 2)
    p, g = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    return float(np.linalg.norm(np.diff(p, axis=0) - np.diff(g, axis=0), axis=-1).mean())


def window_metrics(pred_lips: np.ndarray, gt_lips: np.ndarray, pred_vertices: np.ndarray,
                   gt_vertices: np.ndarray) -> dict[str, float]:
    """LDE, LVE, EDE, EVE of one window in both readings (inputs in metres).

    pred_lips, gt_lips: (T, K, 3) inner-lip points; pred_vertices, gt_vertices: (T, V, 3) full meshes.
    Keys ``LDE``...``EVE``: the paper's reading (metres); ``LDE_mm``...``EVE_mm``: per-vertex means in
    mm (velocity errors in mm per frame).
    """
    return {
        "LDE": distance_error(pred_lips, gt_lips),
        "LVE": velocity_error(pred_lips, gt_lips),
        "EDE": distance_error(pred_vertices, gt_vertices),
        "EVE": velocity_error(pred_vertices, gt_vertices),
        "LDE_mm": 1000.0 * mean_vertex_distance(pred_lips, gt_lips),
        "LVE_mm": 1000.0 * mean_vertex_velocity_error(pred_lips, gt_lips),
        "EDE_mm": 1000.0 * mean_vertex_distance(pred_vertices, gt_vertices),
        "EVE_mm": 1000.0 * mean_vertex_velocity_error(pred_vertices, gt_vertices),
    }


def pearson_r(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two (N,) series; NaN when either is constant or N < 2 (undefined)."""
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"series of different lengths {a.shape} and {b.shape}")
    if len(a) < 2 or np.ptp(a) <= 1e-12 * max(1.0, np.abs(a).max()) or np.ptp(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def mean_metrics(per_window: list[dict[str, float]]) -> dict[str, float]:
    """Average of per-window metric dicts (each window has the same T, so this is the mean over frames)."""
    if not per_window:
        raise ValueError("no windows to average")
    return {k: float(np.mean([w[k] for w in per_window])) for k in per_window[0]}

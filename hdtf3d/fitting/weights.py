"""Per-landmark weights of the 478 MediaPipe landmarks for the rigid camera fit.

Rule (weights are relative; the fit only uses their ratios):

- 1.0 for the mesh landmarks.
- 0.5 for the face-oval (silhouette) landmarks: they slide along the visible contour as the head
  turns, so they match fixed model points poorly, and they are MediaPipe's noisiest outputs.
  Exception: the oval landmarks that MediaPipe's own rigid-pose Procrustes basis uses
  (``geometry_pipeline_metadata_landmarks.pbtxt``: forehead and upper cheek points on the skull)
  keep 1.0 — MediaPipe treats them as stable for head pose.
- 0.0 for the 10 iris landmarks (468..477): they follow the gaze, which the rigid fit does not model.
"""

from __future__ import annotations

import numpy as np

NUM_LANDMARKS = 478
IRIS_IDS = tuple(range(468, 478))

# Vertex ids of MediaPipe's FACEMESH_FACE_OVAL connections (mediapipe 0.10.21,
# python/solutions/face_mesh_connections.py).
FACE_OVAL_IDS = (
    10, 21, 54, 58, 67, 93, 103, 109, 127, 132, 136, 148, 149, 150, 152, 162, 172, 176,
    234, 251, 284, 288, 297, 323, 332, 338, 356, 361, 365, 377, 378, 379, 389, 397, 400, 454,
)

# Landmark ids of MediaPipe's procrustes_landmark_basis (face geometry pipeline metadata).
PROCRUSTES_BASIS_IDS = (
    4, 6, 10, 33, 54, 67, 117, 119, 121, 127, 129, 132, 133, 136, 143, 147, 198, 205,
    263, 284, 297, 346, 348, 350, 356, 358, 361, 362, 365, 372, 376, 420, 425,
)

OVAL_WEIGHT = 0.5
IRIS_WEIGHT = 0.0


def mediapipe_landmark_weights() -> np.ndarray:
    """Relative fit weights of the MediaPipe landmarks, ``(478,)`` float64 in [0, 1] (rule above)."""
    weights = np.ones(NUM_LANDMARKS, dtype=np.float64)
    oval = sorted(set(FACE_OVAL_IDS) - set(PROCRUSTES_BASIS_IDS))
    weights[oval] = OVAL_WEIGHT
    weights[list(IRIS_IDS)] = IRIS_WEIGHT
    return weights


def replication_counts(weights: np.ndarray, copies_at_max: int) -> np.ndarray:
    """Integer copies per point approximating ``weights (K,)`` for solvers without point weights.

    pycolmap's pose refinement minimises ``sum_i rho(|r_i|^2)`` with no per-point weight; feeding
    a point n times multiplies its term by exactly n, so weights quantised to multiples of
    ``max(weights) / copies_at_max`` are reproduced exactly (a point rounding to 0 copies is
    dropped). Returns ``(K,)`` int64.
    """
    weights = np.asarray(weights, dtype=np.float64)
    if weights.ndim != 1 or not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise ValueError("landmark weights must be a finite, non-negative (K,) array")
    top = float(weights.max()) if weights.size else 0.0
    if top <= 0.0:
        raise ValueError("landmark weights are all zero")
    return np.floor(weights / top * copies_at_max + 0.5).astype(np.int64)

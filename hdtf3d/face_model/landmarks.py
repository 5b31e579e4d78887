"""Landmark embeddings (barycentric points on the mesh surface) and MediaPipe landmark id constants.

* FLAME's ``mediapipe_landmark_embedding.npz``: ``lmk_face_idx (K,)``, ``lmk_b_coords (K,3)``,
  ``landmark_indices (K,)`` (the MediaPipe ids, K = 105 for FLAME). The demo model's
  ``demo_mediapipe_embedding.npz`` uses the same keys (K = 478, one-hot barycentrics).
* DECA's ``landmark_embedding.npy``: a pickled dict (read with the restricted unpickler) holding
  the 51 static points, the 17-point yaw-dependent contour (79 yaw bins) and the full 68 points.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.array_files import read_npz
from hdtf3d.errors import AssetError
from hdtf3d.face_model import lbs
from hdtf3d.face_model.flame import write_npz
from hdtf3d.face_model.pickle_io import load_pickled_npy

# MediaPipe inner-lip contour (FACEMESH_LIPS inner loop), ordered from the subject's right mouth
# corner (78) across to the left corner (308). The corners close both the upper and the lower
# contour in FACEMESH_LIPS, so both lists include them: lip distances (LDE / LVE) pair the lists
# element-wise, and the corner pairs then contribute zero by construction.
MP_INNER_LIP_UPPER: tuple[int, ...] = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308)
MP_INNER_LIP_LOWER: tuple[int, ...] = (78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308)
MP_NUM_LANDMARKS = 478
DECA_YAW_BINS = 39  # contour tables cover round(yaw) in [-39, 39] degrees (79 rows)


@dataclass(frozen=True)
class LandmarkEmbedding:
    """face_idx ``(K,)`` int64 triangle ids, bary ``(K, 3)`` float64, landmark_ids ``(K,)`` int64."""

    face_idx: np.ndarray
    bary: np.ndarray
    landmark_ids: np.ndarray


def _check_embedding(path: Path, emb: LandmarkEmbedding) -> LandmarkEmbedding:
    k = emb.face_idx.shape[0]
    if emb.face_idx.ndim != 1 or emb.bary.shape != (k, 3) or emb.landmark_ids.shape != (k,):
        raise AssetError(
            path,
            f"embedding shapes disagree: {emb.face_idx.shape}, {emb.bary.shape}, {emb.landmark_ids.shape}",
        )
    if not np.isfinite(emb.bary).all() or np.abs(emb.bary.sum(1) - 1.0).max() > 1e-3:
        raise AssetError(path, "barycentric coordinates must be finite and sum to 1")
    if k and emb.face_idx.min() < 0:
        raise AssetError(path, "negative face index")
    return emb


def load_mediapipe_embedding(path: Path | str) -> LandmarkEmbedding:
    """Load FLAME's (or the demo's) MediaPipe embedding .npz; AssetError(path, reason) on any problem."""
    path = Path(path)
    if not path.is_file():
        raise AssetError(path, "landmark embedding file not found")
    npz = read_npz(path)  # declared sizes checked against the file and a limit before reading
    missing = [k for k in ("lmk_face_idx", "lmk_b_coords", "landmark_indices") if k not in npz]
    if missing:
        raise AssetError(path, f"missing keys {missing}")
    try:
        emb = LandmarkEmbedding(
            face_idx=npz["lmk_face_idx"].astype(np.int64).reshape(-1),
            bary=npz["lmk_b_coords"].astype(np.float64),
            landmark_ids=npz["landmark_indices"].astype(np.int64).reshape(-1),
        )
    except (ValueError, TypeError) as exc:
        raise AssetError(path, f"embedding arrays cannot be read: {exc}") from exc
    return _check_embedding(path, emb)


def save_mediapipe_embedding(emb: LandmarkEmbedding, path: Path | str) -> None:
    """Write ``emb`` with FLAME's key names (reproducible bytes)."""
    write_npz(
        Path(path),
        {
            "lmk_face_idx": emb.face_idx.astype(np.int64),
            "lmk_b_coords": emb.bary.astype(np.float32),
            "landmark_indices": emb.landmark_ids.astype(np.int64),
        },
    )


@dataclass(frozen=True)
class Deca68Embedding:
    """DECA's 68-point embedding.

    static: the 51 inner points (iBUG 17..67). dynamic_face_idx ``(79, 17)`` / dynamic_bary
    ``(79, 17, 3)``: contour (iBUG 0..16) per yaw bin. full: all 68 points for a frontal face.
    """

    static: LandmarkEmbedding
    dynamic_face_idx: np.ndarray
    dynamic_bary: np.ndarray
    full: LandmarkEmbedding


def load_deca68_embedding(path: Path | str) -> Deca68Embedding:
    """Load DECA's ``landmark_embedding.npy`` (pickled dict) without ``allow_pickle``."""
    path = Path(path)
    if not path.is_file():
        raise AssetError(path, "landmark embedding file not found")
    raw: Any = load_pickled_npy(path)
    keys = (
        "static_lmk_faces_idx",
        "static_lmk_bary_coords",
        "dynamic_lmk_faces_idx",
        "dynamic_lmk_bary_coords",
        "full_lmk_faces_idx",
        "full_lmk_bary_coords",
    )
    if not isinstance(raw, dict) or any(k not in raw for k in keys):
        raise AssetError(path, f"expected a dict with keys {list(keys)}")
    a = {k: np.asarray(raw[k]) for k in keys}

    def emb(face_key: str, bary_key: str, ids: np.ndarray) -> LandmarkEmbedding:
        e = LandmarkEmbedding(
            a[face_key].astype(np.int64).reshape(-1), a[bary_key].astype(np.float64).reshape(-1, 3), ids
        )
        return _check_embedding(path, e)

    static = emb("static_lmk_faces_idx", "static_lmk_bary_coords", np.arange(17, 68))
    full = emb("full_lmk_faces_idx", "full_lmk_bary_coords", np.arange(68))
    dyn_f = a["dynamic_lmk_faces_idx"].astype(np.int64)
    dyn_b = a["dynamic_lmk_bary_coords"].astype(np.float64)
    nbins = 2 * DECA_YAW_BINS + 1
    if dyn_f.shape != (nbins, 17) or dyn_b.shape != (nbins, 17, 3):
        raise AssetError(
            path, f"dynamic contour must be ({nbins},17)/({nbins},17,3), got {dyn_f.shape}/{dyn_b.shape}"
        )
    return Deca68Embedding(static=static, dynamic_face_idx=dyn_f, dynamic_bary=dyn_b, full=full)


def vertices_to_landmarks(vertices: np.ndarray, faces: np.ndarray, emb: LandmarkEmbedding) -> np.ndarray:
    """Barycentric landmarks: ``vertices (B, V, 3)``, ``faces (F, 3)`` -> ``(B, K, 3)``."""
    tri = vertices[:, faces[emb.face_idx]]  # (B, K, 3 corners, 3 xyz)
    return np.einsum("bkcx,kc->bkx", tri, emb.bary)


def vertices_to_landmarks_torch(vertices: Any, faces: Any, emb: LandmarkEmbedding) -> Any:
    """Torch twin of :func:`vertices_to_landmarks` (differentiable in ``vertices``)."""
    import torch

    face_idx = torch.as_tensor(emb.face_idx, device=vertices.device)
    bary = torch.as_tensor(emb.bary, dtype=vertices.dtype, device=vertices.device)
    tri = vertices[:, torch.as_tensor(faces, device=vertices.device)[face_idx]]
    return torch.einsum("bkcx,kc->bkx", tri, bary)


def deca_yaw_bins(rot_global: np.ndarray, rot_neck: np.ndarray) -> np.ndarray:
    """Contour row per frame: ``rot_global (B, 3)``, ``rot_neck (B, 3)`` axis-angle -> ``(B,)`` int64.

    The head rotation is ``R = R_global @ R_neck``; its yaw (Euler angle about y) is
    ``atan2(-R[2,0], hypot(R[0,0], R[1,0]))``. DECA's table is indexed by ``a = round(-yaw_deg)``
    clipped to [-39, 39]: row ``a`` for ``a >= 0`` and row ``39 - a`` (40..78) for ``a < 0``.
    """
    r = lbs.rodrigues(rot_global) @ lbs.rodrigues(rot_neck)
    yaw = np.arctan2(-r[:, 2, 0], np.hypot(r[:, 0, 0], r[:, 1, 0]))
    a = np.clip(np.round(-np.degrees(yaw)), -DECA_YAW_BINS, DECA_YAW_BINS).astype(np.int64)
    return np.where(a >= 0, a, DECA_YAW_BINS - a)


def deca68_landmarks(
    vertices: np.ndarray, faces: np.ndarray, emb: Deca68Embedding, yaw_bins: np.ndarray | None = None
) -> np.ndarray:
    """iBUG-68 landmarks ``(B, 68, 3)`` from ``vertices (B, V, 3)``.

    With ``yaw_bins (B,)`` (see :func:`deca_yaw_bins`) the 17 contour points follow the head yaw
    (DECA's dynamic contour); without, the frontal ``full`` embedding is used.
    """
    if yaw_bins is None:
        return vertices_to_landmarks(vertices, faces, emb.full)
    inner = vertices_to_landmarks(vertices, faces, emb.static)
    tri = vertices[
        np.arange(vertices.shape[0])[:, None, None], faces[emb.dynamic_face_idx[yaw_bins]]
    ]  # (B,17,3,3)
    contour = np.einsum("bkcx,bkc->bkx", tri, emb.dynamic_bary[yaw_bins])
    return np.concatenate([contour, inner], axis=1)

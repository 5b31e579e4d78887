"""Per-frame rigid camera fit of the face model's landmarks to the MediaPipe 2D landmarks.

Convention: schemas/frame.v1.json ``conventions.camera`` (see hdtf3d.fitting.projection).

Per clip:
1. Focal length: fixed from ``config.fov_deg`` or estimated (hdtf3d.fitting.focal) on up to
   ``config.focal_frames`` valid frames spread evenly over the clip.
2. All frames at once (hdtf3d.fitting.batch_pose): closed-form weak-perspective init per frame,
   then a weighted robust (Cauchy) Levenberg-Marquardt refinement. pycolmap's per-call refinement
   was measured at 8-25 ms/frame on this (shared) machine against ~1 ms/frame for the batched
   numpy LM, and cannot weight landmarks; it is kept for what it does best, RANSAC.
3. Recovery of frames over the residual gate, in order: LM warm-started from the nearest earlier
   good frame (at most ``max_warm_gap_frames`` back); pycolmap RANSAC PnP (LO-RANSAC + Cauchy
   refinement; landmark weights by point replication, ``replication_counts``) then LM; LM from
   ``seed_translation`` (e.g. ``seed_from_weak_perspective``) with a frontal rotation. A candidate
   replaces the current pose only if it lowers the residual.
4. Residual: RMS reprojection error over the landmarks of non-zero weight, unweighted, pixels;
   ``ok`` = fitted and residual <= ``residual_gate`` x the landmarks' 2D bounding-box diagonal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdtf3d.fitting.batch_pose import affine_init, refine_poses
from hdtf3d.fitting.config import CameraConfig
from hdtf3d.fitting.focal import estimate_focal
from hdtf3d.fitting.pose import PoseSolver
from hdtf3d.fitting.projection import (
    FLIP,
    focal_from_fov,
    project_points,
    seed_from_weak_perspective,
    weak_perspective_full,
)
from hdtf3d.fitting.rotations import matrix_to_rotvec
from hdtf3d.fitting.weights import replication_counts
from hdtf3d.order_stats import distinct

__all__ = [
    "CameraTrack",
    "fit_camera",
    "project_points",
    "seed_from_weak_perspective",
    "weak_perspective_full",
]


@dataclass(frozen=True)
class CameraTrack:
    """Fitted camera of a clip.

    rotation: (N, 3) axis-angle cam_rotation (NaN where not fitted); translation: (N, 3) metres,
    OpenCV camera frame; focal_px: shared focal; principal_point: (2,) pixels; residual_px: (N,)
    RMS reprojection error (NaN where not fitted); ok: (N,) fitted and within the residual gate;
    focal_source: "fov", "estimated", "estimated_at_bound" or "fov_no_fit" (see focal.estimate_focal).
    """

    rotation: np.ndarray
    translation: np.ndarray
    focal_px: float
    principal_point: np.ndarray
    residual_px: np.ndarray
    ok: np.ndarray
    focal_source: str


_CHUNK = 256  # frames per batched refinement (bounds memory: ~CHUNK * K * 12 floats)


def _usable_weights(image_points: np.ndarray, model_points: np.ndarray, valid: np.ndarray,
                    weights: np.ndarray, config: CameraConfig) -> np.ndarray:
    """Per-frame landmark weights ``(N, K)``: 0 where a point is unusable or the frame has too few."""
    usable = (np.all(np.isfinite(image_points), -1) & np.all(np.isfinite(model_points), -1)
              & (weights > 0)[None, :] & np.asarray(valid, bool)[:, None])
    usable &= (usable.sum(1) >= config.min_points)[:, None]
    return np.where(usable, weights[None, :], 0.0)


def _gate_px(image_points: np.ndarray, w: np.ndarray, config: CameraConfig) -> np.ndarray:
    """Residual gate ``(N,)`` px: ``residual_gate`` x diagonal of the used landmarks' 2D bounding box."""
    used = (w > 0)[..., None]
    lo = np.where(used, image_points, np.inf).min(1)
    hi = np.where(used, image_points, -np.inf).max(1)
    with np.errstate(invalid="ignore"):
        return config.residual_gate * np.linalg.norm(hi - lo, axis=1)


def _rms(rot: np.ndarray, trans: np.ndarray, model: np.ndarray, uv: np.ndarray, w: np.ndarray,
         focal: float, pp: np.ndarray) -> np.ndarray:
    """Unweighted RMS residual ``(B,)`` px over the points with w > 0 (inf where behind the camera)."""
    cam = np.einsum("bij,bkj->bki", rot, model) + trans[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.sum((focal * cam[..., :2] / cam[..., 2:3] + pp - uv) ** 2, axis=-1)
        used = w > 0
        behind = np.any(used & ~(cam[..., 2] > 0), axis=1)
        rms = np.sqrt(np.sum(np.where(used, err, 0.0), axis=1) / np.maximum(used.sum(1), 1))
    return np.where(behind | ~np.isfinite(rms), np.inf, rms)


def fit_camera(
    model_points: np.ndarray, image_points: np.ndarray, valid: np.ndarray, weights: np.ndarray,
    image_size: tuple[int, int], config: CameraConfig, *, seed_translation: np.ndarray | None = None,
    seed_focal_px: float | None = None,
) -> CameraTrack:
    """Fit the clip's camera.

    model_points: (N, K, 3) face-model landmarks per frame (model space, metres; expression and
    jaw applied, no global rotation); image_points: (N, K, 2) detected landmarks, full-frame pixels;
    valid: (N,) frames with a face; weights: (K,) relative landmark weights (e.g.
    ``mediapipe_landmark_weights()``); image_size: (width, height); seed_translation: optional
    (N, 3) translation guesses used when PnP fails; seed_focal_px: the focal those guesses were
    made with (their depth is rescaled to the clip's fitted focal; None: already consistent).
    Returns a ``CameraTrack``.
    """
    model_points = np.asarray(model_points, np.float64)
    image_points = np.asarray(image_points, np.float64)
    weights = np.asarray(weights, np.float64)
    n, k = image_points.shape[:2]
    if model_points.shape != (n, k, 3) or image_points.shape != (n, k, 2) or weights.shape != (k,):
        raise ValueError(f"fit_camera: shapes model {model_points.shape}, image {image_points.shape}, "
                         f"weights {weights.shape} do not match (N, K, 3), (N, K, 2), (K,)")
    width, height = int(image_size[0]), int(image_size[1])
    pp = np.array(config.principal_point if config.principal_point is not None else (width / 2, height / 2),
                  dtype=np.float64)
    copies = replication_counts(weights, config.copies_at_max)
    w = _usable_weights(image_points, model_points, valid, weights * (copies > 0), config)
    fit_frames = np.flatnonzero(w.sum(1) > 0)
    gate = _gate_px(image_points, w, config)
    used = (w > 0)[..., None]  # unused points (NaN allowed there) are zeroed: weight 0 everywhere
    image_points = np.where(used, image_points, 0.0)
    model_points = np.where(used, model_points, 0.0)

    if config.focal_mode == "fov":
        focal, source = focal_from_fov(config.fov_deg, width), "fov"
    elif config.focal_mode == "estimate":
        count = min(config.focal_frames, fit_frames.size)
        spread = np.linspace(0, fit_frames.size - 1, count).round().astype(int)
        sub = fit_frames[distinct(spread)] if count else fit_frames
        focal, source = estimate_focal(model_points[sub], image_points[sub], w[sub], (width, height), pp,
                                       config)
    else:
        raise ValueError(f"CameraConfig.focal_mode must be 'estimate' or 'fov', got {config.focal_mode!r}")

    if seed_translation is not None and seed_focal_px is not None:
        # depth of a weak-perspective seed is proportional to the focal; x, y are not
        scale = np.array([1.0, 1.0, focal / seed_focal_px])
        seed_translation = np.asarray(seed_translation, np.float64) * scale
    rot = np.full((n, 3, 3), np.nan)
    trans = np.full((n, 3), np.nan)
    residual = np.full(n, np.inf)
    for start in range(0, fit_frames.size, _CHUNK):
        ids = fit_frames[start:start + _CHUNK]
        r0, t0 = affine_init(model_points[ids], image_points[ids], w[ids], focal, pp)
        _update(ids, r0, t0, model_points, image_points, w, focal, pp, config, rot, trans, residual)
    _recover(fit_frames, gate, model_points, image_points, w, copies, focal, pp, (width, height), config,
             rot, trans, residual, seed_translation)

    fitted = np.isfinite(residual)
    rotation = np.full((n, 3), np.nan)
    if fitted.any():
        rotation[fitted] = matrix_to_rotvec(FLIP @ rot[fitted])
    trans[~fitted] = np.nan
    residual[~fitted] = np.nan
    ok = fitted & (np.nan_to_num(residual, nan=np.inf) <= gate)
    return CameraTrack(rotation, trans, float(focal), pp, residual, ok, source)


def _update(ids: np.ndarray, r0: np.ndarray, t0: np.ndarray, model: np.ndarray, uv: np.ndarray, w: np.ndarray,
            focal: float, pp: np.ndarray, config: CameraConfig, rot: np.ndarray, trans: np.ndarray,
            residual: np.ndarray) -> None:
    """Refine frames ``ids`` from ``r0 (B,3,3)``, ``t0 (B,3)``; keep results that lower the residual."""
    if ids.size == 0:
        return
    good = np.isfinite(r0).all((1, 2)) & np.isfinite(t0).all(1)
    ids, r0, t0 = ids[good], r0[good], t0[good]
    r1, t1 = refine_poses(r0, t0, model[ids], uv[ids], w[ids], focal, pp, config.robust_scale_px,
                          config.max_iterations)
    rms = _rms(r1, t1, model[ids], uv[ids], w[ids], focal, pp)
    better = rms < residual[ids]
    sel = ids[better]
    rot[sel], trans[sel], residual[sel] = r1[better], t1[better], rms[better]


def _recover(fit_frames: np.ndarray, gate: np.ndarray, model: np.ndarray, uv: np.ndarray, w: np.ndarray,
             copies: np.ndarray, focal: float, pp: np.ndarray, image_size: tuple[int, int],
             config: CameraConfig, rot: np.ndarray, trans: np.ndarray, residual: np.ndarray,
             seed_translation: np.ndarray | None) -> None:
    """Frames over the gate: warm start from the nearest earlier good frame, then RANSAC PnP
    (pycolmap, weights by point replication), then the seed translation with a frontal rotation."""
    bad = fit_frames[~(residual[fit_frames] <= gate[fit_frames])]
    if bad.size == 0:
        return
    good = fit_frames[residual[fit_frames] <= gate[fit_frames]]
    if good.size:
        pos = np.searchsorted(good, bad) - 1
        near = (pos >= 0) & (bad - good[np.maximum(pos, 0)] <= config.max_warm_gap_frames)
        src = good[pos[near]]
        _update(bad[near], rot[src], trans[src], model, uv, w, focal, pp, config, rot, trans, residual)
    bad = bad[~(residual[bad] <= gate[bad])]
    if bad.size == 0:
        return
    solver = PoseSolver(image_size, focal, pp, config)
    found, inits = [], []
    for i in bad:
        rep = np.repeat(np.arange(w.shape[1]), np.where(w[i] > 0, copies, 0))
        pose = solver.ransac(uv[i, rep], model[i, rep])
        if pose is not None:
            found.append(i)
            inits.append(pose)
    if found:
        mats = np.asarray(inits)
        _update(np.asarray(found), mats[:, :, :3], mats[:, :, 3], model, uv, w, focal, pp, config, rot, trans,
                residual)
    bad = bad[~(residual[bad] <= gate[bad])]
    if seed_translation is not None and bad.size:
        seeds = np.asarray(seed_translation, np.float64)[bad]
        frontal = np.broadcast_to(FLIP, (bad.size, 3, 3)).copy()
        _update(bad, frontal, seeds, model, uv, w, focal, pp, config, rot, trans, residual)

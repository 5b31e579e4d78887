"""Shared focal length of a clip: a joint robust fit of focal + the poses of a frame subset.

pycolmap refines a focal length per frame only. One focal shared by many frames plus each frame's
pose is a sparse (block-arrow) least-squares problem: residuals of frame i depend on the focal and
that frame's 6 pose parameters only. ``scipy.optimize.least_squares`` with ``jac_sparsity`` solves
it but took ~5 s for 40 frames x 468 landmarks here (finite differences + LSMR); the analytic
Schur-complement LM of ``batch_pose.refine_focal_and_poses`` solves the same robust problem, with
the landmark weights applied exactly, in a few tens of milliseconds.
"""

from __future__ import annotations

import numpy as np

from hdtf3d.fitting.batch_pose import affine_init, refine_focal_and_poses, refine_poses
from hdtf3d.fitting.config import CameraConfig
from hdtf3d.fitting.projection import focal_from_fov


def focal_bounds(config: CameraConfig, width: int) -> tuple[float, float]:
    """(min, max) focal in pixels from ``config.fov_range_deg`` (wide FOV = short focal)."""
    lo_deg, hi_deg = config.fov_range_deg
    return focal_from_fov(hi_deg, width), focal_from_fov(lo_deg, width)


def estimate_focal(
    model: np.ndarray, uv: np.ndarray, w: np.ndarray, image_size: tuple[int, int],
    principal_point: np.ndarray, config: CameraConfig,
) -> tuple[float, str]:
    """Focal length (px) shared by a subset of frames and how it was obtained.

    model (M, K, 3), uv (M, K, 2), w (M, K) landmark weights (0 = unused) of the subset frames.
    Poses start from the batched closed-form + LM fit at the ``config.fov_deg`` focal; then focal +
    poses are refined jointly. Status: "estimated", "estimated_at_bound" (the fit hit
    ``config.fov_range_deg``) or "fov_no_fit" (no frame to fit: the ``fov_deg`` focal is returned
    and the caller records it).
    """
    width = int(image_size[0])
    f_lo, f_hi = focal_bounds(config, width)
    f0 = float(np.clip(focal_from_fov(config.fov_deg, width), f_lo, f_hi))
    if model.shape[0] == 0:
        return f0, "fov_no_fit"
    rot, trans = affine_init(model, uv, w, f0, principal_point)
    rot, trans = refine_poses(rot, trans, model, uv, w, f0, principal_point, config.robust_scale_px,
                              config.max_iterations)
    keep = np.isfinite(trans).all(1) & (trans[:, 2] > 0)
    if not keep.any():
        return f0, "fov_no_fit"
    return _joint_refine(f0, model[keep], uv[keep], w[keep], rot[keep], trans[keep], principal_point,
                         (f_lo, f_hi), config)


def _joint_refine(
    f_init: float, model: np.ndarray, uv: np.ndarray, w: np.ndarray, rot: np.ndarray, trans: np.ndarray,
    principal_point: np.ndarray, bounds: tuple[float, float], config: CameraConfig,
) -> tuple[float, str]:
    """Joint robust refinement of focal + per-frame poses; returns (focal, status)."""
    focal, _, _ = refine_focal_and_poses(f_init, rot, trans, model, uv, w, principal_point,
                                         config.robust_scale_px, bounds)
    at_bound = bool(np.isclose(focal, bounds[0], rtol=1e-4) or np.isclose(focal, bounds[1], rtol=1e-4))
    return focal, "estimated_at_bound" if at_bound else "estimated"

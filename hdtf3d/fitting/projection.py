"""Camera convention of schemas/frame.v1.json (``conventions.camera`` / ``cam_weak_full``), vectorised.

``X_cam = F @ R(cam_rotation) @ X_model + t`` with ``F = diag(1, -1, -1)`` (model y-up/z-out to
OpenCV y-down/z-forward) and ``u = f X_cam.x / X_cam.z + cx``, ``v = f X_cam.y / X_cam.z + cy``.
In pycolmap terms: ``cam_from_world.rotation = F @ R`` and ``cam_from_world.translation = t``.
"""

from __future__ import annotations

import math

import numpy as np

from hdtf3d.fitting.rotations import rotvec_to_matrix

FLIP = np.diag([1.0, -1.0, -1.0])


def rotation_matrices(rotation: np.ndarray) -> np.ndarray:
    """Axis-angle ``(N, 3)`` -> rotation matrices ``(N, 3, 3)``."""
    return rotvec_to_matrix(rotation)


def project_points(
    model_points: np.ndarray, rotation: np.ndarray, translation: np.ndarray, focal_px: float,
    principal_point: np.ndarray,
) -> np.ndarray:
    """Project ``model_points (N, K, 3)`` with per-frame ``rotation (N, 3)`` (axis-angle, the
    schema's cam_rotation) and ``translation (N, 3)`` (metres, OpenCV camera frame) to full-frame
    pixels ``(N, K, 2)``; ``principal_point`` is ``(2,)``."""
    cam = camera_points(model_points, rotation, translation)
    return focal_px * cam[..., :2] / cam[..., 2:3] + np.asarray(principal_point, np.float64)


def camera_points(model_points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """``X_cam = F R X + t`` for ``model_points (N, K, 3)``, ``rotation (N, 3)``, ``translation (N, 3)``."""
    rot = FLIP @ rotation_matrices(rotation)
    return np.einsum("nij,nkj->nki", rot, np.asarray(model_points, np.float64)) + translation[:, None, :]


def focal_from_fov(fov_deg: float, width: int) -> float:
    """Focal length in pixels of a horizontal field of view ``fov_deg`` over ``width`` pixels."""
    return 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)


def weak_perspective_full(
    rotation: np.ndarray, translation: np.ndarray, focal_px: float, principal_point: np.ndarray,
    model_points: np.ndarray | None = None,
) -> np.ndarray:
    """Equivalent orthographic camera ``[s, u0, v0]`` in full-frame pixels, ``(N, 3)``.

    Convention ``cam_weak_full``: ``u = u0 + s x``, ``v = v0 - s y`` with ``(x, y, z) = R X_model``.
    With ``model_points (N, K, 3)`` it is the least-squares fit to the perspective projections of
    those points (exact for a flat face); without, the first-order expansion at the model origin:
    ``s = f / t_z``, ``(u0, v0) = f (t_x, t_y) / t_z + (cx, cy)``. Rotation ``(N, 3)``, translation
    ``(N, 3)``, principal point ``(2,)``; NaN rows stay NaN.
    """
    translation = np.asarray(translation, np.float64)
    pp = np.asarray(principal_point, np.float64)
    if model_points is None:
        s = focal_px / translation[:, 2]
        return np.column_stack([s, s * translation[:, 0] + pp[0], s * translation[:, 1] + pp[1]])
    rotated = np.einsum("nij,nkj->nki", rotation_matrices(rotation), np.asarray(model_points, np.float64))
    uv = project_points(model_points, rotation, translation, focal_px, pp)
    x, y = rotated[..., 0], rotated[..., 1]
    xc, yc = x - x.mean(1, keepdims=True), y - y.mean(1, keepdims=True)
    uc = uv[..., 0] - uv[..., 0].mean(1, keepdims=True)
    vc = uv[..., 1] - uv[..., 1].mean(1, keepdims=True)
    s = np.sum(xc * uc - yc * vc, axis=1) / np.sum(xc**2 + yc**2, axis=1)
    u0 = uv[..., 0].mean(1) - s * x.mean(1)
    v0 = uv[..., 1].mean(1) + s * y.mean(1)
    return np.column_stack([s, u0, v0])


def seed_from_weak_perspective(
    cam_weak: np.ndarray, crop_affine: np.ndarray, focal_px: float, principal_point: np.ndarray,
    crop_size: int = 224,
) -> np.ndarray:
    """Translation guess ``(N, 3)`` (metres, OpenCV camera frame) from the encoder's crop camera.

    ``cam_weak (N, 3)`` is DECA/EMOCA's ``[s, tx, ty]``: a model point (x, y) lands at normalised
    crop coordinates ``(s (x + tx), -s (y + ty))`` and crop pixels ``(p + 1) crop_size / 2``.
    ``crop_affine (N, 2, 3)`` maps full-frame pixels to crop pixels. The model origin's full-frame
    pixel and the full-frame scale ``s_full`` (pixels per metre) give depth ``f / s_full`` and the
    back-projected x, y. ``principal_point`` is ``(2,)``.
    """
    cam_weak = np.asarray(cam_weak, np.float64)
    affine = np.asarray(crop_affine, np.float64)
    half = crop_size / 2.0
    s, tx, ty = cam_weak[:, 0], cam_weak[:, 1], cam_weak[:, 2]
    origin_crop = np.stack([half * (s * tx + 1.0), half * (1.0 - s * ty)], axis=1)  # (N, 2)
    lin = affine[:, :, :2]
    origin_full = np.linalg.solve(lin, (origin_crop - affine[:, :, 2])[..., None])[..., 0]
    s_full = half * s / np.sqrt(np.abs(np.linalg.det(lin)))
    depth = focal_px / s_full
    xy = (origin_full - np.asarray(principal_point, np.float64)) * (depth / focal_px)[:, None]
    return np.column_stack([xy, depth])

"""Posed geometry of a shard's frames: face model + the optimised camera (schema convention)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdtf3d.face_model.flame import FaceModel, FaceModelData
from hdtf3d.face_model.landmarks import LandmarkEmbedding, vertices_to_landmarks
from hdtf3d.fitting.projection import project_points


@dataclass(frozen=True)
class FrameParams:
    """Per-frame parameters needed to pose and project the model (N frames).

    shape (D_s,) clip identity; expression (N, D_e); pose_jaw, pose_neck, pose_eye_left, pose_eye_right,
    cam_rotation, cam_translation (N, 3); focal_px (N,); principal_point_px (N, 2).
    """

    shape: np.ndarray
    expression: np.ndarray
    pose_jaw: np.ndarray
    pose_neck: np.ndarray
    pose_eye_left: np.ndarray
    pose_eye_right: np.ndarray
    cam_rotation: np.ndarray
    cam_translation: np.ndarray
    focal_px: np.ndarray
    principal_point_px: np.ndarray


def finite_frames(p: FrameParams) -> np.ndarray:
    """(N,) bool: frames whose expression, jaw and camera rotation/translation are finite."""
    return (
        np.isfinite(p.expression).all(1)
        & np.isfinite(p.pose_jaw).all(1)
        & np.isfinite(p.cam_rotation).all(1)
        & np.isfinite(p.cam_translation).all(1)
    )


def posed_vertices(model: FaceModel, p: FrameParams, idx: np.ndarray) -> np.ndarray:
    """Model-space vertices (len(idx), V, 3) of frames ``idx`` (global pose zero; NaN neck/eyes -> 0)."""
    return model.forward(
        shape=np.broadcast_to(p.shape, (idx.size, p.shape.shape[0])),
        expression=p.expression[idx],
        pose_jaw=p.pose_jaw[idx],
        pose_neck=np.nan_to_num(p.pose_neck[idx]),
        pose_eye_left=np.nan_to_num(p.pose_eye_left[idx]),
        pose_eye_right=np.nan_to_num(p.pose_eye_right[idx]),
    ).vertices


def posed_pixels(
    model: FaceModel, data: FaceModelData, emb: LandmarkEmbedding, p: FrameParams
) -> tuple[np.ndarray, np.ndarray]:
    """Project model vertices and landmarks into the image.

    Returns (vertices_px (N, V, 2), landmarks_px (N, K, 2)); rows of frames with non-finite
    parameters are NaN.
    """
    n = p.expression.shape[0]
    ok = finite_frames(p)
    v_px = np.full((n, data.v_template.shape[0], 2), np.nan)
    l_px = np.full((n, len(emb.landmark_ids), 2), np.nan)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return v_px, l_px
    vertices = posed_vertices(model, p, idx)
    lmk = vertices_to_landmarks(vertices, data.faces, emb)
    # focal length and principal point are shared by the clip (schema conventions.camera)
    f, pp = float(p.focal_px[idx[0]]), p.principal_point_px[idx[0]]
    rot, tr = p.cam_rotation[idx], p.cam_translation[idx]
    v_px[idx] = project_points(vertices, rot, tr, f, pp)
    l_px[idx] = project_points(lmk, rot, tr, f, pp)
    return v_px, l_px

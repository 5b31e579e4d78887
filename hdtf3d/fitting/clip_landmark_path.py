"""The landmark path of the whole-clip stage (``ExpressionFitConfig.enabled``): expression, jaw, eyes and
the clip shape fitted to the face model's landmarks (478 for the demo model, FLAME's 105 + none of the
iris), then smoothed so that the stored camera and the stored geometry agree.

Order: prior means (encoder outputs, or zero for demo / absent encoders) -> rigid camera of the
prior-mean geometry (start, and the clip's focal) -> ``fit_expression`` (shape + per frame
expression, jaw, eyes, camera) -> RTS smoothing of the camera -> ``refit_local`` (expression, jaw,
eyes under the smoothed camera) -> light RTS smoothing of those (``response_s``, no gate).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hdtf3d.face_model.loaded import FaceAssets
from hdtf3d.fitting.camera import CameraTrack, fit_camera
from hdtf3d.fitting.clip_measurements import ClipMeasurements
from hdtf3d.fitting.config import CameraConfig, ExpressionFitConfig, IdentityConfig, KalmanGroupConfig
from hdtf3d.fitting.expression_fit import (
    ExpressionFit,
    FitData,
    fit_expression,
    fit_landmark_weights,
    refit_local,
)
from hdtf3d.fitting.identity import clip_identity
from hdtf3d.fitting.kalman import cv_process_std, rts_smooth, smooth_rotations
from hdtf3d.fitting.landmark_basis import (
    LandmarkBases,
    apply_shape,
    joint_rotations,
    landmarks,
    shared_landmark_bases,
)
from hdtf3d.fitting.projection import project_points
from hdtf3d.fitting.weights import mediapipe_landmark_weights
from hdtf3d.order_stats import median
from hdtf3d.stage_timer import StageTimer


@dataclass(frozen=True)
class Priors:
    """What the fit's Tikhonov priors pull towards: expression (N, E), jaw (N, 3), shape (S,); mode
    "encoder" (the smoothed encoder outputs and their clip shape) or "zero"."""

    expression: np.ndarray
    jaw: np.ndarray
    shape: np.ndarray
    mode: str


@dataclass(frozen=True)
class LandmarkStage:
    """Smoothed fitted geometry of a clip (N frames) and what the metadata records.

    bases: the clip's landmark bases; stored: the stored values (clip shape, smoothed expression,
    jaw and eye poses, NaN where the smoother has no value; the smoothed camera they were fitted
    under; ``ok`` / ``cost`` of the re-fit); raw: that re-fit before its light smoothing; fit: the
    per-frame fit (camera free); gated_rotation / gated_translation (N,) the camera smoother gated
    the frame; start_camera the rigid start (its focal is the clip's); info: metadata
    ``expression_fit`` (source, prior mode, cost).
    """

    bases: LandmarkBases
    stored: ExpressionFit
    raw: ExpressionFit
    fit: ExpressionFit
    gated_rotation: np.ndarray
    gated_translation: np.ndarray
    start_camera: CameraTrack
    info: dict[str, Any]


def prior_mode(config: ExpressionFitConfig, encoders_informative: bool) -> str:
    """ "encoder" or "zero": what the priors pull towards (``config.prior_mean`` resolved)."""
    mode = config.prior_mean
    if mode == "auto":
        return "encoder" if encoders_informative else "zero"
    if mode == "encoder" and not encoders_informative:
        raise ValueError("expression_fit.prior_mean='encoder' needs encoder outputs (encoders are off)")
    return mode


def model_points(
    bases: LandmarkBases,
    shape: np.ndarray,
    expression: np.ndarray,
    jaw: np.ndarray,
    eye_left: np.ndarray,
    eye_right: np.ndarray,
) -> np.ndarray:
    """Model-space landmarks ``(N, K, 3)`` of the clip shape and per-frame parameters (NaN -> 0)."""
    rot = joint_rotations(np.nan_to_num(jaw), np.nan_to_num(eye_left), np.nan_to_num(eye_right))
    return landmarks(apply_shape(bases, shape), np.nan_to_num(expression), rot)


def smooth(values: np.ndarray, valid: np.ndarray, cfg: KalmanGroupConfig, ts: np.ndarray) -> np.ndarray:
    """The RTS-smoothed values (N, D) of one group (NaN where the smoother has none)."""
    return rts_smooth(values, valid, cfg, timestamps_s=ts).mean


def priors(
    meas: ClipMeasurements, mode: str, expression: np.ndarray, jaw: np.ndarray, identity: IdentityConfig
) -> Priors:
    """The priors of ``mode``; ``expression``/``jaw`` (N, D) are the smoothed encoder outputs."""
    n, n_expr, n_shape = meas.num_frames, meas.codes.expression.shape[1], meas.codes.shape.shape[1]
    if mode == "encoder":
        beta0 = clip_identity(meas.codes.shape, meas.face_found, config=identity)
        return Priors(np.nan_to_num(expression), np.nan_to_num(jaw), beta0, mode)
    return Priors(np.zeros((n, n_expr)), np.zeros((n, 3)), np.zeros(n_shape), mode)


def landmark_stage(
    meas: ClipMeasurements,
    image_size: tuple[int, int],
    face: FaceAssets,
    camera: CameraConfig,
    smoothing: dict[str, KalmanGroupConfig],
    lf: ExpressionFitConfig,
    prior: Priors,
    seed_translation: np.ndarray,
    seed_focal: float,
    timer: StageTimer,
) -> LandmarkStage:
    """Run the path: fit, smooth the camera, re-fit expression / jaw / eyes under the smoothed
    camera, smooth those lightly. ``seed_translation`` (N, 3) and ``seed_focal`` start the rigid fit."""
    found = meas.face_found
    n = found.shape[0]
    ts = meas.timestamp_s
    emb = face.embedding
    with timer("fit"):
        n_shape, n_expr = meas.codes.shape.shape[1], meas.codes.expression.shape[1]
        bases = shared_landmark_bases(face.data, emb, n_shape, n_expr)
        psi0, jaw0, beta0 = prior.expression, prior.jaw, prior.shape
        zeros = np.zeros((n, 3))
        start_pts = model_points(bases, beta0, psi0, jaw0, zeros, zeros)
        image_pts = meas.landmarks_px[:, emb.landmark_ids].astype(np.float64)
        cam0 = fit_camera(
            start_pts, image_pts, found, mediapipe_landmark_weights()[emb.landmark_ids], image_size,
            camera, seed_translation=seed_translation, seed_focal_px=seed_focal,
        )  # fmt: skip
        weights = fit_landmark_weights(emb.landmark_ids, lf.iris_weight, lf.inner_lip_weight)
        data = FitData(image_pts, weights, cam0.focal_px, cam0.principal_point, psi0, jaw0, beta0)
        fit = fit_expression(bases, data, found & cam0.ok, cam0.rotation, cam0.translation, lf)
    with timer("smooth"):
        rot = smooth_rotations(np.where(fit.ok[:, None], fit.cam_rotation, np.nan), fit.ok,
                               smoothing["cam_rotation"], ts)  # fmt: skip
        trans = rts_smooth(fit.cam_translation, fit.ok, smoothing["cam_translation"], timestamps_s=ts)
    with timer("fit"):  # the stored geometry is fitted under the stored (smoothed) camera
        local = refit_local(bases, fit, data, rot.mean, trans.mean, lf)
    with timer("smooth"):
        fast, eyes = _fit_group(lf.response_s), _fit_group(lf.eye_response_s)
        expression = smooth(local.expression, local.ok, fast, ts)
        jaw = smooth(local.pose_jaw, local.ok, fast, ts)
        eye_l = smooth(local.pose_eye_left, local.ok, eyes, ts)
        eye_r = smooth(local.pose_eye_right, local.ok, eyes, ts)
    # a tracked frame the fit could not reach and the smoother did not bridge keeps the prior mean
    for value, mean in ((expression, psi0), (jaw, jaw0), (eye_l, zeros), (eye_r, zeros)):
        hole = found & ~np.isfinite(value).all(1)
        value[hole] = mean[hole]
    stored = replace(local, expression=expression, pose_jaw=jaw, pose_eye_left=eye_l, pose_eye_right=eye_r,
                     cam_rotation=rot.mean, cam_translation=trans.mean)  # fmt: skip
    info = _info(prior.mode, local, len(emb.landmark_ids))
    return LandmarkStage(bases, stored, local, fit, rot.gated, trans.gated, cam0, info)


def _info(mode: str, local: ExpressionFit, num_landmarks: int) -> dict[str, Any]:
    """The shard metadata's ``expression_fit``."""
    cost = local.cost[local.ok]
    return {
        "expression_source": "encoder+landmarks" if mode == "encoder" else "landmarks",
        "prior_mean": mode,
        "prior_note": "priors pull towards the encoders' smoothed outputs"
        if mode == "encoder"
        else "zero-mean priors: the encoders are demo weights or not run, their outputs carry no information",
        "fitted_frames": int(local.ok.sum()),
        "cost_median_mm2": median(cost) if cost.size else float("nan"),
        "landmarks": int(num_landmarks),
    }


def _fit_group(response_s: float) -> KalmanGroupConfig:
    """Smoother of fitted parameters: response time ``response_s``, no outlier gate (the amount of
    smoothing depends on the response time only; the nominal std sets no threshold here)."""
    return KalmanGroupConfig(process_std=cv_process_std(1.0, response_s), measurement_std=1.0, gate_sigma=0.0)


def stored_camera(
    stage: LandmarkStage,
    model_pts: np.ndarray,
    image_pts: np.ndarray,
    weights: np.ndarray,
    residual_gate: float,
) -> CameraTrack:
    """The ``CameraTrack`` of the stored camera: the smoothed camera, its residual against the stored
    geometry (RMS over the landmarks of non-zero camera weight, px) and ``ok`` where the per-frame fit
    ran and that residual is within the camera fit's gate (``CameraConfig.residual_gate``)."""
    cam0, rot, trans = stage.start_camera, stage.stored.cam_rotation, stage.stored.cam_translation
    n = model_pts.shape[0]
    defined = stage.fit.ok & np.isfinite(rot).all(1) & np.isfinite(trans).all(1)
    residual = np.full(n, np.nan)
    if defined.any():
        px = project_points(model_pts[defined], rot[defined], trans[defined], cam0.focal_px,
                            cam0.principal_point)  # fmt: skip
        used = (weights > 0)[None] & np.isfinite(image_pts[defined]).all(-1)
        err = np.where(used, np.sum((px - np.nan_to_num(image_pts[defined])) ** 2, -1), 0.0)
        residual[defined] = np.sqrt(err.sum(1) / np.maximum(used.sum(1), 1))
    seen = ((weights > 0)[None] & np.isfinite(image_pts).all(-1))[..., None]
    lo = np.where(seen, image_pts, np.inf).min(1)
    hi = np.where(seen, image_pts, -np.inf).max(1)
    with np.errstate(invalid="ignore"):
        diag = np.linalg.norm(hi - lo, axis=1)
    ok = defined & (np.nan_to_num(residual, nan=np.inf) <= residual_gate * diag)
    return CameraTrack(rot, trans, cam0.focal_px, cam0.principal_point, residual, ok, cam0.focal_source)

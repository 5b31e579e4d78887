"""Clip-level landmark fit: clip shape beta + per-frame expression, jaw, eye poses and camera.

Alternates the batched per-frame LM of ``landmark_lm.refine_frames`` (beta fixed) with a
Gauss-Newton step on beta over ``shape_frames`` frames spread over the clip, in which each frame's
unknowns are eliminated exactly (Schur complement of the joint normal equations), so the step
accounts for what expression and camera would absorb. beta has a Tikhonov prior towards ``beta0``.
Initial camera: the rigid fit (``hdtf3d.fitting.camera.fit_camera``) of the prior-mean geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdtf3d import threads
from hdtf3d.face_model import lbs
from hdtf3d.fitting.config import ExpressionFitConfig
from hdtf3d.fitting.landmark_basis import LandmarkBases, apply_shape
from hdtf3d.fitting.landmark_jacobian import linearise, system
from hdtf3d.fitting.landmark_lm import frame_chunks, refine_frames
from hdtf3d.fitting.landmark_problem import (
    FrameState,
    Priors,
    Problem,
    add_priors,
    apply_step,
    frame_cost,
    log_so3,
    make_problem,
)
from hdtf3d.fitting.lip_metrics import INNER_LIP
from hdtf3d.fitting.projection import FLIP
from hdtf3d.fitting.rotations import matrix_to_rotvec, rotvec_to_matrix
from hdtf3d.fitting.weights import IRIS_IDS, mediapipe_landmark_weights
from hdtf3d.order_stats import distinct


def fit_landmark_weights(
    landmark_ids: np.ndarray, iris_weight: float, inner_lip_weight: float = 1.0
) -> np.ndarray:
    """Weights ``(K,)`` of the embedding's landmarks for the fit: the camera fit's rule
    (``mediapipe_landmark_weights``) with the iris landmarks at ``iris_weight`` and the 20 inner-lip
    landmarks (``lip_metrics.INNER_LIP``) at ``inner_lip_weight``."""
    w = mediapipe_landmark_weights()
    w[list(IRIS_IDS)] = iris_weight
    w[list(INNER_LIP)] = inner_lip_weight
    return w[np.asarray(landmark_ids)]


@dataclass(frozen=True)
class FitData:
    """What a clip is fitted to (N frames, K landmarks of the embedding), and the priors' means.

    uv (N, K, 2) detected landmarks px (NaN where missing); weights (K,) landmark weights
    (``fit_landmark_weights``); focal_px, principal_point (2,) the clip's intrinsics; psi0 (N, E) /
    jaw0 (N, 3) prior means (and the start) of expression and jaw; beta0 (S,) the shape prior mean.
    """

    uv: np.ndarray
    weights: np.ndarray
    focal_px: float
    principal_point: np.ndarray
    psi0: np.ndarray
    jaw0: np.ndarray
    beta0: np.ndarray

    def priors(self, idx: np.ndarray, config: ExpressionFitConfig) -> Priors:
        """The per-frame fit's priors of frames ``idx``."""
        return Priors(np.asarray(self.psi0[idx], np.float64), np.asarray(self.jaw0[idx], np.float64),
                      config.lam_expression, config.lam_jaw, config.lam_eyes)  # fmt: skip


def _fit_order(bases: LandmarkBases, data: FitData) -> tuple[LandmarkBases, np.ndarray, np.ndarray]:
    """Bases, landmarks ``uv (N, K, 2)`` and ``weights (K,)`` in ``group_order`` (the fit's results do
    not depend on the landmark order; contiguous groups save copies)."""
    order, ordered = bases.group_ordered
    return ordered, data.uv[:, order], np.asarray(data.weights)[order]


@dataclass(frozen=True)
class ExpressionFit:
    """Result of ``fit_expression`` (N frames).

    shape (S,) clip beta; expression (N, E), pose_jaw / pose_eye_left / pose_eye_right (N, 3)
    axis-angle; cam_rotation / cam_translation (N, 3) the per-frame camera of the fit; all NaN
    where ``ok`` (N,) is False; cost (N,) final per-frame cost (mm^2, NaN where not fitted).
    """

    shape: np.ndarray
    expression: np.ndarray
    pose_jaw: np.ndarray
    pose_eye_left: np.ndarray
    pose_eye_right: np.ndarray
    cam_rotation: np.ndarray
    cam_translation: np.ndarray
    ok: np.ndarray
    cost: np.ndarray


def shape_step(
    bases: LandmarkBases, pb: Problem, st: FrameState, beta: np.ndarray, beta0: np.ndarray, lam_shape: float
) -> np.ndarray:
    """One damped Gauss-Newton step on the clip shape over the frames of ``pb``/``st``; the new beta
    ``(S,)``. The frames' unknowns are eliminated (Schur complement); the step is halved until the
    joint cost (with the frames' predicted updates) decreases, at most 4 times (else beta stays)."""
    s = bases.n_shape
    shape = bases.shape_groups

    def part(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sub, sst = pb.take(idx), st.take(idx)
        return system(sub, sst, linearise(sub, sst), extra=shape)

    parts = threads.map_ordered(part, frame_chunks(st.psi.shape[0]))
    h, g = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    d = h.shape[1] - s
    a, b, gx = h[:, :d, :d].copy(), h[:, :d, d:], g[:, :d].copy()
    add_priors(pb, st, a, gx)
    c, gb = np.sum(h[:, d:, d:], axis=0), np.sum(g[:, d:], axis=0)
    m = st.psi.shape[0]
    ainv_b = np.linalg.solve(a, b)
    ainv_g = np.linalg.solve(a, gx[..., None])[..., 0]
    h_red = c - b.reshape(-1, s).T @ ainv_b.reshape(-1, s) + lam_shape * m * np.eye(s)
    g_red = gb - b.reshape(-1, s).T @ ainv_g.reshape(-1) + lam_shape * m * (beta - beta0)
    d_beta = -np.linalg.solve(h_red, g_red)

    def total(bt: np.ndarray, frames: FrameState) -> float:
        sub = Problem(apply_shape(bases, bt), pb.uv, pb.w, pb.focal, pb.pp, pb.scale, pb.c_mm, pb.priors)
        return float(np.sum(frame_cost(sub, frames))) + lam_shape * m * float(np.sum((bt - beta0) ** 2))

    before = total(beta, st)
    for _ in range(4):
        dx = -(ainv_g + np.einsum("nis,s->ni", ainv_b, d_beta))
        if total(beta + d_beta, apply_step(st, dx)) < before:
            return beta + d_beta
        d_beta = 0.5 * d_beta
    return beta


def refit_local(
    bases: LandmarkBases,
    fit: ExpressionFit,
    data: FitData,
    rotation: np.ndarray,
    translation: np.ndarray,
    config: ExpressionFitConfig,
) -> ExpressionFit:
    """Re-fit expression, jaw and eyes of the frames of ``fit.ok`` with the camera held at
    ``rotation`` / ``translation`` (N, 3) (e.g. the smoothed camera), from ``fit``'s values, shape
    ``fit.shape``; frames where that camera is undefined are dropped (ok False)."""
    bases, uv, weights = _fit_order(bases, data)
    n = uv.shape[0]
    ok = fit.ok & np.isfinite(rotation).all(1) & np.isfinite(translation).all(1)
    idx = np.flatnonzero(ok)
    out = {
        k: np.full((n, v.shape[1]), np.nan)
        for k, v in (
            ("expression", fit.expression),
            ("jaw", fit.pose_jaw),
            ("eye_left", fit.pose_jaw),
            ("eye_right", fit.pose_jaw),
        )
    }
    cost_full = np.full(n, np.nan)
    if idx.size:
        usable = np.isfinite(uv[idx]).all(-1) & (weights > 0)[None]
        joints = (fit.pose_jaw, fit.pose_eye_left, fit.pose_eye_right)
        st = FrameState(
            FLIP @ rotvec_to_matrix(rotation[idx]),
            np.asarray(translation[idx], np.float64).copy(),
            fit.expression[idx].copy(),
            np.stack([lbs.rodrigues(x[idx]) for x in joints], 1),
        )
        st, cost = refine_frames(
            apply_shape(bases, fit.shape), np.where(usable[..., None], uv[idx], 0.0),
            np.where(usable, weights[None], 0.0), st, data.focal_px,
            np.asarray(data.principal_point, np.float64), data.priors(idx, config), config.robust_scale_mm,
            config.refit_iterations, fixed_camera=True,
        )  # fmt: skip
        theta = log_so3(st.rot)
        for key, value in (
            ("expression", st.psi),
            ("jaw", theta[:, 0]),
            ("eye_left", theta[:, 1]),
            ("eye_right", theta[:, 2]),
        ):
            out[key][idx] = value
        cost_full[idx] = cost
    cam_r = np.where(ok[:, None], rotation, np.nan)
    cam_t = np.where(ok[:, None], translation, np.nan)
    return ExpressionFit(
        fit.shape,
        out["expression"],
        out["jaw"],
        out["eye_left"],
        out["eye_right"],
        cam_r,
        cam_t,
        ok,
        cost_full,
    )


def fit_expression(
    bases: LandmarkBases,
    data: FitData,
    valid: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    config: ExpressionFitConfig,
) -> ExpressionFit:
    """Fit the clip to ``data``: valid (N,) frames to fit (a camera start is needed: finite
    ``rotation``/``translation`` (N, 3), schema convention)."""
    bases, uv, weights = _fit_order(bases, data)
    psi0, jaw0 = data.psi0, data.jaw0
    focal_px, principal_point = data.focal_px, data.principal_point
    n = uv.shape[0]
    e, s = bases.n_expr, bases.n_shape
    usable = np.isfinite(uv).all(-1) & (weights > 0)[None]
    ok = (
        np.asarray(valid, bool)
        & np.isfinite(rotation).all(1)
        & np.isfinite(translation).all(1)
        & np.isfinite(psi0).all(1)
        & np.isfinite(jaw0).all(1)
        & (usable.sum(1) >= 12)
    )
    idx = np.flatnonzero(ok)
    nan3 = np.full((n, 3), np.nan)
    beta0 = np.asarray(data.beta0, np.float64).reshape(s)
    if idx.size == 0:
        nan = np.full((n, e), np.nan)
        return ExpressionFit(beta0.copy(), nan, nan3, nan3.copy(), nan3.copy(), nan3.copy(), nan3.copy(), ok,
                             np.full(n, np.nan))  # fmt: skip
    w = np.where(usable[idx], weights[None], 0.0)
    uvi = np.where(usable[idx][..., None], uv[idx], 0.0)
    eye = np.broadcast_to(np.eye(3), (idx.size, 3, 3)).copy()
    st = FrameState(
        FLIP @ rotvec_to_matrix(rotation[idx]),
        np.asarray(translation[idx], np.float64).copy(),
        np.asarray(psi0[idx], np.float64).copy(),
        np.stack([lbs.rodrigues(jaw0[idx]), eye, eye.copy()], 1),
    )
    priors = data.priors(idx, config)
    beta = beta0.copy()
    pp = np.asarray(principal_point, np.float64)
    sub = distinct(np.linspace(0, idx.size - 1, min(config.shape_frames, idx.size)).round().astype(int))
    sub_priors = Priors(
        priors.psi0[sub], priors.jaw0[sub], priors.lam_expression, priors.lam_jaw, priors.lam_eyes
    )
    sst = st.take(sub)
    for _ in range(config.shape_rounds):  # clip shape on a subset of frames, then every frame
        fb = apply_shape(bases, beta)
        sst, _ = refine_frames(fb, uvi[sub], w[sub], sst, focal_px, pp, sub_priors, config.robust_scale_mm,
                               config.iterations)  # fmt: skip
        pb = make_problem(fb, uvi[sub], w[sub], sst, focal_px, pp, sub_priors, config.robust_scale_mm)
        beta = shape_step(bases, pb, sst, beta, beta0, config.lam_shape)
    st.put(sub, sst)
    st, cost = refine_frames(
        apply_shape(bases, beta), uvi, w, st, focal_px, pp, priors, config.robust_scale_mm,
        config.frame_iterations,
    )

    def put(values: np.ndarray, width: int) -> np.ndarray:
        out = np.full((n, width), np.nan)
        out[idx] = values
        return out

    theta = log_so3(st.rot)
    cost_full = np.full(n, np.nan)
    cost_full[idx] = cost
    return ExpressionFit(
        shape=beta, expression=put(st.psi, e), pose_jaw=put(theta[:, 0], 3),
        pose_eye_left=put(theta[:, 1], 3), pose_eye_right=put(theta[:, 2], 3),
        cam_rotation=put(matrix_to_rotvec(FLIP @ st.rc), 3),
        cam_translation=put(st.t, 3), ok=ok, cost=cost_full,
    )  # fmt: skip

"""The landmark fit's problem: per-frame unknowns, data, priors, cost and steps (no derivatives).

Unknowns of frame n (``FrameState``): camera ``Rc = F R(cam_rotation)`` and ``t`` (schema
``conventions.camera``), expression ``psi (E,)``, jaw / left eye / right eye rotations. The clip shape
beta is fixed (``hdtf3d.fitting.landmark_basis.apply_shape``). Cost of a frame, in millimetres on the
face (pixels divided by the frame's scale ``s = f / t_z``):

    sum_k w_k c^2 log(1 + |r_k|^2 / (s c)^2) / (s^2 sum_k w_k)               (Cauchy, scale c mm)
      + lam_e |psi - psi0|^2 + lam_j |theta_jaw - theta0|^2 + lam_eye (|theta_l|^2 + |theta_r|^2)

``r_k`` the reprojection error of landmark k in pixels. A step ``(N, D)``, D = 15 + E, is ordered
[d_cam_rotation, d_t, d_jaw, d_eye_l, d_eye_r, psi] (``RIGID`` = 15 camera and joint entries first);
rotations move by left increments ``R <- exp(d) R``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdtf3d.face_model import lbs
from hdtf3d.fitting.landmark_basis import FrameBases, landmarks

RIGID = 15  #: camera (6) and joint (9) entries of a step, before the expression


@dataclass(frozen=True)
class Priors:
    """Tikhonov priors of the per-frame fit (means per frame, weights per unit squared, mm^2 units).

    psi0 (N, E) expression mean; jaw0 (N, 3) jaw mean (axis-angle); lam_expression, lam_jaw,
    lam_eyes weights (mm^2 of mean landmark error per unit^2 of coefficient / radian).
    """

    psi0: np.ndarray
    jaw0: np.ndarray
    lam_expression: float
    lam_jaw: float
    lam_eyes: float


@dataclass
class FrameState:
    """Per-frame unknowns (N frames): rc (N, 3, 3) camera-from-model rotation (``F R``), t (N, 3)
    metres, psi (N, E), rot (N, 3, 3, 3) jaw / eye_left / eye_right rotation matrices."""

    rc: np.ndarray
    t: np.ndarray
    psi: np.ndarray
    rot: np.ndarray

    def take(self, idx: np.ndarray) -> FrameState:
        return FrameState(self.rc[idx], self.t[idx], self.psi[idx], self.rot[idx])

    def put(self, idx: np.ndarray, other: FrameState) -> None:
        self.rc[idx], self.t[idx], self.psi[idx], self.rot[idx] = other.rc, other.t, other.psi, other.rot


def log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> axis-angle ``(..., 3)`` (angles below pi)."""
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    w = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(theta > 1e-6, theta / (2.0 * np.sin(theta)), 0.5 + theta**2 / 12.0)
    return w * scale[..., None]


def inv_left_jacobian(theta: np.ndarray) -> np.ndarray:
    """``J_l^{-1}(theta)`` ``(..., 3, 3)`` of SO(3): ``log(exp(d) exp(theta)) ~ theta + J_l^{-1} d``."""
    a = np.linalg.norm(theta, axis=-1)[..., None, None]
    k = lbs.skew(theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(a > 1e-4, 1.0 / a**2 - (1.0 + np.cos(a)) / (2.0 * a * np.sin(a)), 1.0 / 12.0)
    return np.eye(3) - 0.5 * k + c * (k @ k)


@dataclass(frozen=True)
class Problem:
    """One batch of frames to fit: bases, detected landmarks uv (N, K, 2) px, weights w (N, K),
    focal px, principal point pp (2,), scale (N,) px per mm, Cauchy scale c_mm, priors."""

    fb: FrameBases
    uv: np.ndarray  # (N, K, 2)
    w: np.ndarray  # (N, K) landmark weights, 0 = unused
    focal: float
    pp: np.ndarray
    scale: np.ndarray  # (N,) px per mm
    c_mm: float
    priors: Priors
    fixed_camera: bool = False

    def take(self, idx: np.ndarray) -> Problem:
        p = self.priors
        pri = Priors(p.psi0[idx], p.jaw0[idx], p.lam_expression, p.lam_jaw, p.lam_eyes)
        return Problem(
            self.fb,
            self.uv[idx],
            self.w[idx],
            self.focal,
            self.pp,
            self.scale[idx],
            self.c_mm,
            pri,
            self.fixed_camera,
        )


def project(pb: Problem, st: FrameState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Model landmarks L, camera points P (N, K, 3) and residuals r (N, K, 2) px."""
    lm = landmarks(pb.fb, st.psi, st.rot)
    p = lm @ np.swapaxes(st.rc, 1, 2) + st.t[:, None, :]
    z = np.where(p[..., 2:3] > 1e-6, p[..., 2:3], np.nan)
    return lm, p, pb.focal * p[..., :2] / z + pb.pp - pb.uv


def prior_residuals(pb: Problem, st: FrameState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """psi - psi0 (N, E), jaw angle residual (N, 3), eye angles (N, 2, 3)."""
    theta = log_so3(st.rot)  # (N, 3, 3)
    return st.psi - pb.priors.psi0, theta[:, 0] - pb.priors.jaw0, theta[:, 1:]


def frame_cost(pb: Problem, st: FrameState, r: np.ndarray | None = None) -> np.ndarray:
    """Robust data cost + priors per frame ``(N,)`` (inf where a point is behind the camera)."""
    if r is None:
        r = project(pb, st)[2]
    s2 = pb.scale[:, None] ** 2
    c2 = pb.c_mm**2
    e2 = np.sum(r**2, axis=-1) / s2  # mm^2
    data = np.sum(pb.w * c2 * np.log1p(e2 / c2), axis=1) / np.sum(pb.w, axis=1)
    de, dj, dy = prior_residuals(pb, st)
    pri = pb.priors
    cost = (
        data
        + pri.lam_expression * np.sum(de**2, 1)
        + pri.lam_jaw * np.sum(dj**2, 1)
        + pri.lam_eyes * np.sum(dy**2, (1, 2))
    )
    return np.where(np.isfinite(cost), cost, np.inf)


def add_priors(pb: Problem, st: FrameState, h: np.ndarray, g: np.ndarray) -> None:
    """Add the Tikhonov priors' Gauss-Newton terms to ``h (N, D, D)`` and ``g (N, D)`` in place."""
    e = st.psi.shape[1]
    de, dj, dy = prior_residuals(pb, st)
    pri = pb.priors
    ie = np.arange(RIGID, RIGID + e)
    h[:, ie, ie] += pri.lam_expression
    g[:, RIGID:] += pri.lam_expression * de
    jinv = inv_left_jacobian(log_so3(st.rot))  # (N, 3, 3, 3)
    for i, (lam, res) in enumerate(((pri.lam_jaw, dj), (pri.lam_eyes, dy[:, 0]), (pri.lam_eyes, dy[:, 1]))):
        sl = slice(6 + 3 * i, 9 + 3 * i)
        ji = jinv[:, i]
        h[:, sl, sl] += lam * np.swapaxes(ji, 1, 2) @ ji
        g[:, sl] += lam * np.einsum("nab,na->nb", ji, res)


def apply_step(st: FrameState, step: np.ndarray) -> FrameState:
    """``st`` moved by ``step (N, D)`` (order as in the module docstring)."""
    rot = np.stack([lbs.rodrigues(step[:, 6 + 3 * i : 9 + 3 * i]) @ st.rot[:, i] for i in range(3)], 1)
    return FrameState(lbs.rodrigues(step[:, :3]) @ st.rc, st.t + step[:, 3:6], st.psi + step[:, RIGID:], rot)


def make_problem(
    fb: FrameBases,
    uv: np.ndarray,
    w: np.ndarray,
    st: FrameState,
    focal: float,
    pp: np.ndarray,
    priors: Priors,
    robust_scale_mm: float,
    fixed_camera: bool = False,
) -> Problem:
    """The ``Problem`` of frames in state ``st``; the px-per-mm scale is taken at its depth and kept."""
    scale = focal / (1000.0 * st.t[:, 2])
    return Problem(
        fb,
        uv,
        w,
        float(focal),
        np.asarray(pp, np.float64),
        scale,
        float(robust_scale_mm),
        priors,
        fixed_camera,
    )

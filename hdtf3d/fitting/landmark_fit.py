"""Per-frame fit of expression, jaw, eyes and camera to the 2D landmarks: batched robust Gauss-Newton / LM.

Unknowns of frame n: camera ``Rc = F R(cam_rotation)`` and ``t`` (schema ``conventions.camera``),
expression ``psi (E,)``, jaw / left eye / right eye rotations. The clip shape beta is fixed here
(``hdtf3d.fitting.landmark_basis.apply_shape``; ``hdtf3d.fitting.shape_fit`` estimates it). Cost
of a frame, in millimetres on the face (pixels divided by the frame's scale ``s = f / t_z``):

    sum_k w_k c^2 log(1 + |r_k|^2 / (s c)^2) / (s^2 sum_k w_k)               (Cauchy, scale c mm)
      + lam_e |psi - psi0|^2 + lam_j |theta_jaw - theta0|^2 + lam_eye (|theta_l|^2 + |theta_r|^2)

``r_k`` the reprojection error of landmark k in pixels. Rotations are updated by left increments
``R <- exp(d) R`` with the exact Jacobian of the skinned landmarks (see landmark_basis); the
rotation priors use the inverse left Jacobian of SO(3). All N frames share every numpy operation;
each frame has its own LM damping and keeps a step only when its cost decreases.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdtf3d.face_model import lbs
from hdtf3d.fitting.landmark_basis import FrameBases, landmarks, pose_features, rest_offsets

_TOL = 1e-4  # relative cost decrease below which a frame counts as converged
CHUNK = 32  # frames per numpy batch (bounds memory: ~CHUNK * K * (E + 15) * 60 bytes)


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


def _inv_left_jacobian(theta: np.ndarray) -> np.ndarray:
    """``J_l^{-1}(theta)`` ``(..., 3, 3)`` of SO(3): ``log(exp(d) exp(theta)) ~ theta + J_l^{-1} d``."""
    a = np.linalg.norm(theta, axis=-1)[..., None, None]
    k = lbs.skew(theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(a > 1e-4, 1.0 / a**2 - (1.0 + np.cos(a)) / (2.0 * a * np.sin(a)), 1.0 / 12.0)
    return np.eye(3) - 0.5 * k + c * (k @ k)


def _exp(w: np.ndarray) -> np.ndarray:
    return lbs.rodrigues(w)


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


def _project(pb: Problem, st: FrameState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Model landmarks L, camera points P (N, K, 3) and residuals r (N, K, 2) px."""
    lm = landmarks(pb.fb, st.psi, st.rot)
    p = lm @ np.swapaxes(st.rc, 1, 2) + st.t[:, None, :]
    z = np.where(p[..., 2:3] > 1e-6, p[..., 2:3], np.nan)
    return lm, p, pb.focal * p[..., :2] / z + pb.pp - pb.uv


def _prior_residuals(pb: Problem, st: FrameState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """psi - psi0 (N, E), jaw angle residual (N, 3), eye angles (N, 2, 3)."""
    theta = log_so3(st.rot)  # (N, 3, 3)
    return st.psi - pb.priors.psi0, theta[:, 0] - pb.priors.jaw0, theta[:, 1:]


def frame_cost(pb: Problem, st: FrameState, r: np.ndarray | None = None) -> np.ndarray:
    """Robust data cost + priors per frame ``(N,)`` (inf where a point is behind the camera)."""
    if r is None:
        r = _project(pb, st)[2]
    s2 = pb.scale[:, None] ** 2
    c2 = pb.c_mm**2
    e2 = np.sum(r**2, axis=-1) / s2  # mm^2
    data = np.sum(pb.w * c2 * np.log1p(e2 / c2), axis=1) / np.sum(pb.w, axis=1)
    de, dj, dy = _prior_residuals(pb, st)
    pri = pb.priors
    cost = (
        data
        + pri.lam_expression * np.sum(de**2, 1)
        + pri.lam_jaw * np.sum(dj**2, 1)
        + pri.lam_eyes * np.sum(dy**2, (1, 2))
    )
    return np.where(np.isfinite(cost), cost, np.inf)


def _rotate_rows(rot: np.ndarray, basis_t: np.ndarray) -> np.ndarray:
    """``rot (N, 3, 3)`` applied to ``basis_t (3, R, C)`` -> ``(N, 3, R, C)`` (one batched gemm)."""
    _, rows, cols = basis_t.shape
    return (rot @ basis_t.reshape(3, rows * cols)).reshape(rot.shape[0], 3, rows, cols)


def _local_jacobian(pb: Problem, st: FrameState) -> np.ndarray:
    """d L / d [psi, d_jaw, d_eye_l, d_eye_r] ``(N, 3, K, E + 9)`` in model space (x-major)."""
    fb = pb.fb
    n, e = st.psi.shape
    k = fb.l0.shape[0]
    g = np.zeros((n, 3, k, e + 9))
    g[..., :e] = np.moveaxis(fb.le, 1, 0)[None]
    feat = pose_features(st.rot) if fb.pl is not None else None
    for i, idx in enumerate(fb.rows):
        g[:, :, idx, :e] += _rotate_rows(st.rot[:, i] - np.eye(3), np.moveaxis(fb.qe[i, idx], 1, 0))
        ru = np.einsum("nxy,nky->nkx", st.rot[:, i], rest_offsets(fb, i, idx, st.psi, feat))
        g[:, :, idx, e + 3 * i : e + 3 * i + 3] = -np.moveaxis(lbs.skew(ru), 2, 1)
    if feat is not None and fb.pl is not None and fb.pm is not None:
        for i in range(3):
            for a in range(3):
                d_feat = np.zeros((n, 27))
                d_feat[:, 9 * i : 9 * i + 9] = (lbs.skew(np.eye(3)[a]) @ st.rot[:, i]).reshape(n, 9)
                col = np.einsum("kxf,nf->nkx", fb.pl, d_feat)
                for i2, idx in enumerate(fb.rows):
                    m = np.einsum("kxf,nf->nkx", fb.pm[i2, idx], d_feat)
                    col[:, idx] += np.einsum("nxy,nky->nkx", st.rot[:, i2] - np.eye(3), m)
                g[..., e + 3 * i + a] += np.moveaxis(col, 2, 1)
    return g


def _image_rows(full: np.ndarray, p: np.ndarray, focal: float) -> np.ndarray:
    """Chain camera-space derivatives ``full (N, 3, K, C)`` through the projection at camera points
    ``p (N, K, 3)``: ``(N, 2K, C)``, rows [u_0, v_0, u_1, v_1, ...]."""
    z = p[..., 2]
    fz = (focal / z)[..., None]
    zc = full[:, 2]
    row_u = fz * (full[:, 0] - (p[..., 0] / z)[..., None] * zc)
    row_v = fz * (full[:, 1] - (p[..., 1] / z)[..., None] * zc)
    n, k, c = row_u.shape
    return np.stack([row_u, row_v], axis=2).reshape(n, 2 * k, c)


def _jacobians(
    pb: Problem, st: FrameState, shape_dirs: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """Residual Jacobians and IRLS weights of the data term.

    Returns jac (N, 2K, D) with D = 6 + E + 9 in the order [d_cam_rotation, d_t, psi, d_jaw,
    d_eye_l, d_eye_r]; jac_shape (N, 2K, S) for ``shape_dirs = (lbar_s (K, 3, S), q_s (3, K, 3, S))``
    (None without); per-residual weights (N, 2K) including the 1 / (s^2 sum w) normalisation;
    residuals (N, 2K) px.
    """
    lm, p, r = _project(pb, st)
    n, k = pb.w.shape
    e = st.psi.shape[1]
    y = p - st.t[:, None, :]
    full = np.empty((n, 3, k, 15 + e))
    full[..., :3] = -np.moveaxis(lbs.skew(y), 2, 1)
    full[..., 3:6] = np.eye(3)[None, :, None, :]
    loc = _local_jacobian(pb, st)
    full[..., 6:] = (st.rc @ loc.reshape(n, 3, -1)).reshape(loc.shape)
    jac = _image_rows(full, p, pb.focal)
    jac_shape = None
    if shape_dirs is not None:
        ls, qs = shape_dirs
        dl = np.broadcast_to(np.moveaxis(ls, 1, 0), (n, 3, *ls.shape[::2])).copy()
        for i, idx in enumerate(pb.fb.rows):
            dl[:, :, idx] += _rotate_rows(st.rot[:, i] - np.eye(3), np.moveaxis(qs[i, idx], 1, 0))
        dl = (st.rc @ dl.reshape(n, 3, -1)).reshape(dl.shape)
        jac_shape = _image_rows(dl, p, pb.focal)
    s2 = pb.scale[:, None] ** 2
    irls = pb.w / (1.0 + np.sum(r**2, -1) / (s2 * pb.c_mm**2)) / (s2 * np.sum(pb.w, 1, keepdims=True))
    return jac, jac_shape, np.repeat(irls, 2, axis=1), r.reshape(n, -1)


def _fma(a: np.ndarray, basis_t: np.ndarray) -> np.ndarray:
    """``sum_x a[..., x] basis_t[x]``: ``a (N, R, 3)``, ``basis_t (3, R, C)`` -> ``(N, R, C)``."""
    return a[..., 0:1] * basis_t[0] + a[..., 1:2] * basis_t[1] + a[..., 2:3] * basis_t[2]


def model_rows(
    pb: Problem, st: FrameState, au: np.ndarray, dirs_t: np.ndarray, q_t: list[np.ndarray]
) -> np.ndarray:
    """Image-row Jacobians ``(N, K, 2, C)`` of a linear basis: ``dirs_t (3, K, C)`` the rest-landmark
    part, ``q_t[i] (3, len(rows_i), C)`` the part rotated by joint i (``(R_i - I)``); ``au (N, K, 2, 3)``
    the image rows per model-space displacement."""
    out = np.stack([_fma(au[:, :, 0], dirs_t), _fma(au[:, :, 1], dirs_t)], axis=2)
    for i, idx in enumerate(pb.fb.rows):
        rm = st.rot[:, i] - np.eye(3)
        for c in range(2):
            out[:, idx, c] += _fma(au[:, idx, c] @ rm, q_t[i])
    return out


def image_jacobian(
    pb: Problem, st: FrameState, shape_t: tuple[np.ndarray, list[np.ndarray]] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Residual Jacobian ``(N, 2K, D)`` (D = 6 + E + 9, order of ``_jacobians``), per-residual IRLS
    weights ``(N, 2K)`` (with the ``1 / (s^2 sum w)`` normalisation), residuals ``(N, 2K)`` px and,
    for ``shape_t = (dirs_t (3, K, S), q_t)`` (see ``model_rows``), the shape Jacobian ``(N, 2K, S)``;
    assembled per landmark from ``A_k = d proj / d P_k Rc`` (no (N, 3, K, D) temporaries)."""
    fb = pb.fb
    lm, p, r = _project(pb, st)
    n, k = pb.w.shape
    e = st.psi.shape[1]
    s2 = pb.scale[:, None] ** 2
    wk = pb.w / (1.0 + np.sum(r**2, -1) / (s2 * pb.c_mm**2)) / (s2 * np.sum(pb.w, 1, keepdims=True))
    z = p[..., 2]
    fz = pb.focal / z
    zero = np.zeros_like(fz)
    du = np.stack([fz, zero, -p[..., 0] * fz / z], -1)
    dv = np.stack([zero, fz, -p[..., 1] * fz / z], -1)
    puv = np.stack([du, dv], axis=2)  # d (u, v) / d P (N, K, 2, 3)
    au = puv @ st.rc[:, None]  # image rows per model-space displacement (N, K, 2, 3)
    y = p - st.t[:, None, :]
    jac = np.zeros((n, k, 2, 15 + e))
    jac[..., :3] = np.cross(y[:, :, None, :], puv)  # d/dw of exp(w) y
    jac[..., 3:6] = puv
    jac[..., 6 : 6 + e] = model_rows(pb, st, au, fb.le_t, fb.qe_t)
    feat = pose_features(st.rot) if fb.pl is not None else None
    for i, idx in enumerate(fb.rows):
        ru = rest_offsets(fb, i, idx, st.psi, feat) @ np.swapaxes(st.rot[:, i], 1, 2)
        jac[:, idx, :, 6 + e + 3 * i : 9 + e + 3 * i] = np.cross(ru[:, :, None, :], au[:, idx])
    if feat is not None:
        loc = _local_jacobian(pb, st)[..., e:]  # pose-corrective terms of the joint columns (rare)
        corr = loc + np.moveaxis(_joint_skew(pb, st, feat), 2, 1)
        jac[..., 6 + e :] += np.einsum("nkax,nxkc->nkac", au, corr)
    jac_s = None if shape_t is None else model_rows(pb, st, au, *shape_t).reshape(n, 2 * k, -1)
    return jac.reshape(n, 2 * k, -1), np.repeat(wk, 2, axis=1), r.reshape(n, -1), jac_s


def _normal_equations(pb: Problem, st: FrameState) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton (IRLS) matrix ``H (N, D, D)`` and gradient ``g (N, D)`` of data + priors (order as
    in ``_jacobians``). With ``pb.fixed_camera`` the camera block is pinned (zero step).

    Same values as ``J^T W J`` / ``J^T W r`` of ``_jacobians`` (checked in tests) without forming the
    (N, 2K, D) Jacobian: the expression columns are contracted per landmark through ``A_k = d proj /
    d P_k Rc`` (2 x 3); the expression block is accumulated in float32 (it steers the step only; the
    gradient, hence the converged fit, is float64).
    """
    jac, wr, r, _ = image_jacobian(pb, st)
    jw = (jac * np.sqrt(wr)[..., None]).astype(np.float32)  # H steers the step only
    h = np.einsum("nki,nkj->nij", jw, jw, optimize=True).astype(np.float64)
    g = np.matmul(np.swapaxes(jac, 1, 2), (wr * r)[..., None])[..., 0]
    add_priors(pb, st, h, g)
    if pb.fixed_camera:
        h[:, :6, :] = 0.0
        h[:, :, :6] = 0.0
        h[:, np.arange(6), np.arange(6)] = 1.0
        g[:, :6] = 0.0
    return h, g


def _joint_skew(pb: Problem, st: FrameState, feat: np.ndarray) -> np.ndarray:
    """The skew (rigid) part of the joint columns of ``_local_jacobian``, ``(N, K, 3, 9)``, to subtract."""
    n = st.psi.shape[0]
    out = np.zeros((n, pb.fb.l0.shape[0], 3, 9))
    for i, idx in enumerate(pb.fb.rows):
        ru = np.einsum("nxy,nky->nkx", st.rot[:, i], rest_offsets(pb.fb, i, idx, st.psi, feat))
        out[:, idx, :, 3 * i : 3 * i + 3] = lbs.skew(ru)
    return out


def add_priors(pb: Problem, st: FrameState, h: np.ndarray, g: np.ndarray) -> None:
    """Add the Tikhonov priors' Gauss-Newton terms to ``h (N, D, D)`` and ``g (N, D)`` in place."""
    e = st.psi.shape[1]
    de, dj, dy = _prior_residuals(pb, st)
    pri = pb.priors
    ie = np.arange(6, 6 + e)
    h[:, ie, ie] += pri.lam_expression
    g[:, 6 : 6 + e] += pri.lam_expression * de
    jinv = _inv_left_jacobian(log_so3(st.rot))  # (N, 3, 3, 3)
    for i, (lam, res) in enumerate(((pri.lam_jaw, dj), (pri.lam_eyes, dy[:, 0]), (pri.lam_eyes, dy[:, 1]))):
        sl = slice(6 + e + 3 * i, 9 + e + 3 * i)
        ji = jinv[:, i]
        h[:, sl, sl] += lam * np.swapaxes(ji, 1, 2) @ ji
        g[:, sl] += lam * np.einsum("nab,na->nb", ji, res)


def _apply_step(st: FrameState, step: np.ndarray) -> FrameState:
    e = st.psi.shape[1]
    rot = np.stack([_exp(step[:, 6 + e + 3 * i : 9 + e + 3 * i]) @ st.rot[:, i] for i in range(3)], 1)
    return FrameState(_exp(step[:, :3]) @ st.rc, st.t + step[:, 3:6], st.psi + step[:, 6 : 6 + e], rot)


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


def apply_step(st: FrameState, step: np.ndarray) -> FrameState:
    """``st`` moved by ``step (N, D)`` (order as in ``_jacobians``)."""
    return _apply_step(st, step)


def refine_frames(
    fb: FrameBases,
    uv: np.ndarray,
    w: np.ndarray,
    state: FrameState,
    focal: float,
    pp: np.ndarray,
    priors: Priors,
    robust_scale_mm: float,
    iterations: int,
    fixed_camera: bool = False,
) -> tuple[FrameState, np.ndarray]:
    """Levenberg-Marquardt on all frames from ``state``, ``CHUNK`` frames per numpy batch
    (``fixed_camera``: the camera of ``state`` is kept, only expression, jaw and eyes move).

    uv (N, K, 2) detected landmarks (px), w (N, K) weights (0 = unused; every frame needs some),
    focal px, pp (2,). Returns the refined state and the per-frame cost ``(N,)``.
    """
    st = FrameState(state.rc.copy(), state.t.copy(), state.psi.copy(), state.rot.copy())
    pb = make_problem(fb, uv, w, st, focal, pp, priors, robust_scale_mm, fixed_camera)
    cost = np.empty(uv.shape[0])
    for start in range(0, uv.shape[0], CHUNK):
        idx = np.arange(start, min(start + CHUNK, uv.shape[0]))
        sub = pb.take(idx)
        res, cost[idx] = _refine(sub, st.take(idx), iterations)
        st.put(idx, res)
    return st, cost


def _refine(pb: Problem, st: FrameState, iterations: int) -> tuple[FrameState, np.ndarray]:
    """LM of one batch of frames (in place on ``st``); returns it and the per-frame cost."""
    cost = frame_cost(pb, st)
    lam = np.full(cost.shape[0], 1e-3)
    active = np.isfinite(cost)
    for _ in range(iterations):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        sub, sst = pb.take(idx), st.take(idx)
        h, g = _normal_equations(sub, sst)
        diag = np.maximum(np.diagonal(h, axis1=1, axis2=2), 1e-12)
        damped = h + (lam[idx, None] * diag)[..., None] * np.eye(h.shape[1])
        step = -np.linalg.solve(damped, g[..., None])[..., 0]
        predicted = -np.einsum("ni,ni->n", g, step) - 0.5 * np.einsum("ni,nij,nj->n", step, h, step)
        cand = _apply_step(sst, step)
        new_cost = frame_cost(sub, cand)
        better = new_cost < cost[idx]
        good = idx[better]
        st.put(good, cand.take(np.flatnonzero(better)))
        rel = (cost[good] - new_cost[better]) / np.maximum(cost[good], 1e-12)
        cost[good] = new_cost[better]
        lam[good] = np.maximum(lam[good] / 3.0, 1e-7)
        lam[idx[~better]] *= 4.0
        active[good[rel < _TOL]] = False
        active[idx[predicted <= _TOL * cost[idx]]] = False
        active[idx[~better][lam[idx[~better]] > 1e6]] = False
    return st, cost

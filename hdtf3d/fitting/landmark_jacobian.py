"""Gauss-Newton (IRLS) normal equations of the landmark fit, one batched matrix product per basis.

For landmark k of frame n, a linear basis of the face model (expression, or shape; model-space
columns ``lbar_k (3, C)`` plus ``q_jk (3, C)`` moved by joint j, see ``landmark_basis``) has the
image rows

    J_k = A_k lbar_k + sum_j A_k (R_j - I) q_jk = [A_k, A_k (R_j - I) ...] @ stack_k

with ``A_k = d proj / d P_k Rc`` (2 x 3). Landmarks moved by the same joints form a ``BasisGroup``,
so a group's block is one matmul batched over its landmarks, ``(Kg, 2N, m) @ (Kg, m, C)``, and its
gradient one gemm, ``(N, m Kg) @ (m Kg, C)``: no ``(N, K, 2, C)`` elementwise temporaries. The camera
and joint columns (15, "rigid") are formed directly. Rows are summed in group order (H and g do not
depend on the order). Products for ``H`` are taken in float32 by default (``H`` steers the step
only); the gradient, hence the converged fit, is float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdtf3d.face_model import lbs
from hdtf3d.fitting.landmark_basis import BasisGroup, pose_features, rest_offsets
from hdtf3d.fitting.landmark_problem import RIGID, FrameState, Problem, add_priors, project


@dataclass(frozen=True)
class Linearisation:
    """The data term of N frames linearised at a state (K landmarks), image rows coordinate-major
    (axis 1: u, v), so that one frame's 2K rows are contiguous and a landmark group's rows of all
    frames form one strided matrix.

    wr (N, 2, K) IRLS weight x residual (px); sw (N, K) square roots of the IRLS weights (the
    ``1 / (s^2 sum w)`` normalisation included); au (N, 2, K, 3) ``A_k``, the image rows per
    model-space displacement; rigid (N, 2, K, 15) the camera (6) and joint (9) columns of the
    Jacobian, unweighted; rot_minus_i (N, 3, 3, 3) ``R_j - I`` of the rotated joints.
    """

    wr: np.ndarray
    sw: np.ndarray
    au: np.ndarray
    rigid: np.ndarray
    rot_minus_i: np.ndarray


def _cross(y: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``cross(y, a)`` row by row: ``y (N, K, 3)``, ``a (N, 2, K, 3)`` -> ``(N, 2, K, 3)``."""
    y0, y1, y2 = (y[:, None, :, i] for i in range(3))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    return np.stack([y1 * a2 - y2 * a1, y2 * a0 - y0 * a2, y0 * a1 - y1 * a0], axis=-1)


def linearise(
    pb: Problem, st: FrameState, projected: tuple[np.ndarray, np.ndarray] | None = None
) -> Linearisation:
    """Residuals, IRLS weights and the Jacobian's factors at ``st`` (see ``Linearisation``);
    ``projected``: ``project(pb, st)``'s camera points and residuals when already known."""
    fb = pb.fb
    p, r = projected if projected is not None else project(pb, st)[1:]
    n, k = pb.w.shape
    s2 = pb.scale[:, None] ** 2
    wk = pb.w / (1.0 + np.sum(r**2, -1) / (s2 * pb.c_mm**2)) / (s2 * np.sum(pb.w, 1, keepdims=True))
    z = p[..., 2]
    fz = pb.focal / z
    xz, yz = p[..., 0] / z, p[..., 1] / z
    rc = st.rc[:, None]  # (N, 1, 3, 3)
    au = np.empty((n, 2, k, 3))  # d (u, v) / d P @ Rc, with d u / d P = fz (1, 0, -x/z)
    au[:, 0] = fz[..., None] * (rc[..., 0, :] - xz[..., None] * rc[..., 2, :])
    au[:, 1] = fz[..., None] * (rc[..., 1, :] - yz[..., None] * rc[..., 2, :])
    rigid = np.zeros((n, 2, k, RIGID))
    if not pb.fixed_camera:
        y0, y1, y2 = (p[..., i] - st.t[:, None, i] for i in range(3))
        # d/dw of exp(w) y: cross(y, d (u, v) / d P); d/dt: d (u, v) / d P
        rigid[:, 0, :, 0], rigid[:, 0, :, 1], rigid[:, 0, :, 2] = -fz * y1 * xz, fz * (y2 + y0 * xz), -fz * y1
        rigid[:, 1, :, 0], rigid[:, 1, :, 1], rigid[:, 1, :, 2] = -fz * (y1 * yz + y2), fz * y0 * yz, fz * y0
        rigid[:, 0, :, 3], rigid[:, 0, :, 5] = fz, -fz * xz
        rigid[:, 1, :, 4], rigid[:, 1, :, 5] = fz, -fz * yz
    feat = pose_features(st.rot) if fb.pl is not None else None
    for i, idx in enumerate(fb.rows):
        ru = rest_offsets(fb, i, idx, st.psi, feat) @ np.swapaxes(st.rot[:, i], 1, 2)
        rigid[:, :, idx, 6 + 3 * i : 9 + 3 * i] = _cross(ru, au[:, :, idx])
    if feat is not None:
        rigid[..., 6:] += np.einsum("nckx,nxkd->nckd", au, _local_joint_columns(pb, st))
    return Linearisation(np.moveaxis(wk[..., None] * r, 2, 1), np.sqrt(wk), au, rigid, st.rot - np.eye(3))


def _select(ids: np.ndarray) -> slice | np.ndarray:
    """``ids`` as a slice when they are a contiguous range (landmarks in ``group_order``: no copies)."""
    if ids.size and ids[-1] - ids[0] + 1 == ids.size:
        return slice(int(ids[0]), int(ids[-1]) + 1)
    return ids


def _group_rows(lin: Linearisation, group: BasisGroup) -> np.ndarray:
    """``[A_k, A_k (R_j - I) ...]`` of the group's landmarks, ``(N, 2, Kg, m)``."""
    au = lin.au[:, :, _select(group.ids)]
    if not group.joints:
        return au
    n, _, kg, _ = au.shape
    flat = np.ascontiguousarray(au).reshape(n, 2 * kg, 3)
    parts = [au] + [np.matmul(flat, lin.rot_minus_i[:, j]).reshape(n, 2, kg, 3) for j in group.joints]
    return np.concatenate(parts, axis=-1)


def _group_block(
    lin: Linearisation, group: BasisGroup, stack: np.ndarray, stack_out: np.ndarray, out: np.ndarray
) -> np.ndarray:
    """The gradient ``J^T W r (N, C)`` (float64) of the group's basis ``stack (Kg, m, C)``; its
    weighted image rows ``sqrt(w) J`` are written to ``out`` (a ``(N, 2, Kg, C)`` view) by one matmul
    batched over the group's landmarks, with ``stack_out`` (``stack`` in ``out``'s dtype)."""
    rows = _group_rows(lin, group)
    n, _, kg, m = rows.shape
    sel = _select(group.ids)
    wr = lin.wr[:, :, sel, None]
    v = rows[:, 0] * wr[:, 0] + rows[:, 1] * wr[:, 1]  # (N, Kg, m)
    grad = v.reshape(n, -1) @ stack.reshape(-1, stack.shape[-1])
    cw = (rows * lin.sw[:, None, sel, None]).transpose(2, 0, 1, 3).reshape(kg, 2 * n, m)
    if out.shape[:3] != (n, 2, kg) or out.strides[0] != 2 * out.strides[1] or out.strides[3] != out.itemsize:
        raise ValueError("_group_block: out must be a (N, 2, Kg, C) slice of a C-contiguous (N, 2, K, D)")
    target = out.transpose(2, 0, 1, 3)  # (Kg, N, 2, C): N and 2 merge (strides 2KD and KD)
    target = np.lib.stride_tricks.as_strided(
        target, (kg, 2 * n, out.shape[-1]), (target.strides[0], target.strides[2], target.strides[3])
    )
    np.matmul(cw.astype(out.dtype), stack_out, out=target)
    return grad


def system(
    pb: Problem,
    st: FrameState,
    lin: Linearisation,
    extra: tuple[BasisGroup, ...] | None = None,
    dtype: type = np.float32,
) -> tuple[np.ndarray, np.ndarray]:
    """Data-term ``H (N, C, C)`` and ``g (N, C)`` (float64; ``H``'s products taken in ``dtype``) over
    the columns [camera 6, joints 9, expression E] (+ ``extra``'s S columns: the
    groups of another basis, e.g. the shape, same landmark groups as the expression's)."""
    fb = pb.fb
    n, k = pb.w.shape
    groups = fb.e_groups
    e = groups[0].stack.shape[-1]
    c = RIGID + e + (0 if extra is None else extra[0].stack.shape[-1])
    jw = np.empty((n, 2, k, c), dtype)  # sqrt(w) J, rows in group order
    grad = [np.einsum("nckd,nck->nd", lin.rigid, lin.wr), np.zeros((n, c - RIGID))]
    start = 0
    for i, grp in enumerate(groups):
        stack = grp.stack if extra is None else np.concatenate([grp.stack, extra[i].stack], axis=-1)
        if extra is None and dtype == np.float32:
            stack_out = grp.stack32
        else:
            stack_out = stack.astype(dtype, copy=False)
        stop = start + grp.ids.size
        grad[1] += _group_block(lin, grp, stack, stack_out, jw[:, :, start:stop, RIGID:])
        start = stop
    g = np.concatenate(grad, axis=1)
    order = _select(np.concatenate([grp.ids for grp in groups]))
    jw[..., :RIGID] = lin.rigid[:, :, order] * lin.sw[:, None, order, None]
    flat = jw.reshape(n, 2 * k, c)
    return np.matmul(np.swapaxes(flat, 1, 2), flat).astype(np.float64), g


def normal_equations(
    pb: Problem, st: FrameState, projected: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton (IRLS) matrix ``H (N, D, D)`` and gradient ``g (N, D)`` of data + priors, D = 15 +
    E (order of ``landmark_problem``; ``projected`` as in ``linearise``). With ``pb.fixed_camera`` the
    camera block is pinned (zero step)."""
    h, g = system(pb, st, linearise(pb, st, projected))
    add_priors(pb, st, h, g)
    if pb.fixed_camera:
        h[:, :6, :] = 0.0
        h[:, :, :6] = 0.0
        h[:, np.arange(6), np.arange(6)] = 1.0
        g[:, :6] = 0.0
    return h, g


def _local_joint_columns(pb: Problem, st: FrameState) -> np.ndarray:
    """The pose-corrective part of d L / d [d_jaw, d_eye_l, d_eye_r], ``(N, 3, K, 9)`` in model space
    (the rigid part is in ``linearise``): ``d/dd_a [PL f + sum_j (R_j - I) PM_j f]`` with
    ``d f_i / dd_a = vec(skew(e_a) R_i)``."""
    fb = pb.fb
    assert fb.pl is not None and fb.pm is not None
    n, k = st.psi.shape[0], fb.l0.shape[0]
    g = np.zeros((n, 3, k, 9))
    for i in range(3):
        for a in range(3):
            d_feat = np.zeros((n, 27))
            d_feat[:, 9 * i : 9 * i + 9] = (lbs.skew(np.eye(3)[a]) @ st.rot[:, i]).reshape(n, 9)
            col = np.einsum("kxf,nf->nkx", fb.pl, d_feat)
            for i2, idx in enumerate(fb.rows):
                m = np.einsum("kxf,nf->nkx", fb.pm[i2, idx], d_feat)
                col[:, idx] += np.einsum("nxy,nky->nkx", st.rot[:, i2] - np.eye(3), m)
            g[..., 3 * i + a] = np.moveaxis(col, 2, 1)
    return g

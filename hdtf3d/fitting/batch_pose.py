"""Batched rigid pose refinement of many frames at once (numpy): closed-form init + robust LM.

Poses are pycolmap-style ``cam_from_world`` (``Rc = F @ R(cam_rotation)``, ``t``): a model point X
is seen at ``P = Rc X + t`` and projected to ``f P.xy / P.z + c``. Per-landmark weights enter
exactly (``w_k`` times a Cauchy loss of scale ``c`` px: ``w c^2 log(1 + |r|^2 / c^2)``), which
pycolmap's refinement cannot express, and all B frames share each numpy operation, which makes
this ~1 ms/frame or less where pycolmap's per-call overhead is several ms on a loaded machine.
"""

from __future__ import annotations

import numpy as np

_TOL = 1e-4  # relative robust-cost decrease below which a frame counts as converged


def affine_init(model: np.ndarray, uv: np.ndarray, w: np.ndarray, focal_px: float,
                principal_point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form pose from a weighted affine camera fit (weak perspective).

    model: (B, K, 3), uv: (B, K, 2), w: (B, K) weights (0 = unused). Fits ``uv ~ M X + b`` per
    frame, takes the nearest rotation to the rows of M and the depth from its scale. Returns
    rotations ``(B, 3, 3)`` and translations ``(B, 3)``.
    """
    design = np.concatenate([model, np.ones(model.shape[:2] + (1,))], axis=-1)  # (B, K, 4)
    wd = design * w[..., None]
    normal = np.einsum("bki,bkj->bij", wd, design) + 1e-12 * np.eye(4)
    sol = np.linalg.solve(normal, np.einsum("bki,bkj->bij", wd, uv))  # (B, 4, 2)
    m = np.swapaxes(sol[:, :3, :], 1, 2)  # (B, 2, 3): rows (f / tz) * Rc[0], (f / tz) * Rc[1]
    scale = 0.5 * (np.linalg.norm(m[:, 0], axis=1) + np.linalg.norm(m[:, 1], axis=1))
    rows = m / scale[:, None, None]
    approx = np.concatenate([rows, np.cross(rows[:, 0], rows[:, 1])[:, None, :]], axis=1)
    u, _, vt = np.linalg.svd(approx)
    fix = np.ones((model.shape[0], 3))
    fix[:, 2] = np.sign(np.linalg.det(u @ vt))
    rot = (u * fix[:, None, :]) @ vt
    depth = focal_px / scale
    xy = (sol[:, 3, :] - np.asarray(principal_point)) * (depth / focal_px)[:, None]
    return rot, np.column_stack([xy, depth])


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _exp_so3(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: (B, 3) -> (B, 3, 3)."""
    theta = np.linalg.norm(omega, axis=1)[:, None, None]
    k = _skew(omega)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(theta > 1e-8, np.sin(theta) / theta, 1.0)
        b = np.where(theta > 1e-8, (1 - np.cos(theta)) / theta**2, 0.5)
    return np.eye(3) + a * k + b * (k @ k)


def _coordinate_major(model: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, K, 3), (B, K, 2) -> contiguous (B, 3, K), (B, 2, K)."""
    return np.ascontiguousarray(np.swapaxes(model, 1, 2)), np.ascontiguousarray(np.swapaxes(uv, 1, 2))


def _residuals(rot: np.ndarray, trans: np.ndarray, model_t: np.ndarray, uv_t: np.ndarray, focal_px: float,
                 pp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotated points Y, camera points P (B, 3, K) and residuals r = proj - uv (B, 2, K), from
    model_t (B, 3, K) and uv_t (B, 2, K): coordinate-major, so ``R @ X`` is one batched product."""
    y = rot @ model_t
    p = y + trans[:, :, None]
    z = np.where(p[:, 2:3] > 1e-6, p[:, 2:3], np.nan)
    return y, p, focal_px * p[:, :2] / z + pp[:, None] - uv_t


def _jacobian(y: np.ndarray, p: np.ndarray, focal_px: float) -> np.ndarray:
    """d(projection)/d(rotation increment, translation), parameter-major ``(B, 6, 2, K)``, from
    Y, P ``(B, 3, K)``: every entry is a contiguous (B, K) slab and ``J W J^T`` is one batched
    (6, 2K) @ (2K, 6) product.

    ``P = exp(w) Y + t``: ``dP/dw = -[Y]x`` and ``dP/dt = I``, so row a of the rotation block is
    ``Y x (d proj_a / dP)``; d proj / dP = [[f/z, 0, -f x/z^2], [0, f/z, -f y/z^2]].
    """
    fz = focal_px / p[:, 2]
    u = p[:, 0] * fz / p[:, 2]
    v = p[:, 1] * fz / p[:, 2]
    y0, y1, y2 = y[:, 0], y[:, 1], y[:, 2]
    jac = np.empty((p.shape[0], 6, 2, p.shape[2]))
    jac[:, 3, 0] = jac[:, 4, 1] = fz
    jac[:, 4, 0] = jac[:, 3, 1] = 0.0
    np.negative(u, out=jac[:, 5, 0])
    np.negative(v, out=jac[:, 5, 1])
    np.multiply(jac[:, 5, 0], y1, out=jac[:, 0, 0])
    jac[:, 1, 0] = fz * y2 + u * y0
    np.multiply(fz, y1, out=jac[:, 2, 0])
    np.negative(jac[:, 2, 0], out=jac[:, 2, 0])
    jac[:, 0, 1] = -v * y1 - fz * y2
    np.multiply(v, y0, out=jac[:, 1, 1])
    np.multiply(fz, y0, out=jac[:, 2, 1])
    return jac


def _robust_cost(r: np.ndarray, w: np.ndarray, c2: float) -> np.ndarray:
    """Per-frame weighted Cauchy cost ``(B,)`` of residuals ``r (B, 2, K)`` with weights ``w (B, K)``."""
    cost = np.sum(w * c2 * np.log1p(np.sum(r**2, axis=1) / c2), axis=1)
    return np.where(np.isfinite(cost), cost, np.inf)


def refine_poses(rot: np.ndarray, trans: np.ndarray, model: np.ndarray, uv: np.ndarray, w: np.ndarray,
                 focal_px: float, principal_point: np.ndarray, loss_scale_px: float,
                 iterations: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on all frames at once from ``rot (B, 3, 3)``, ``trans (B, 3)``.

    model (B, K, 3), uv (B, K, 2), w (B, K) (0 = unused). Per-frame damping; a step is kept only
    where it lowers that frame's robust cost. Returns refined ``(B, 3, 3)``, ``(B, 3)``.
    """
    pp = np.asarray(principal_point, np.float64)
    c2 = float(loss_scale_px) ** 2
    rot, trans = rot.copy(), trans.copy()
    model_t, uv_t = _coordinate_major(model, uv)
    nb = rot.shape[0]
    lam = np.full(nb, 1e-3)
    y, p, r = _residuals(rot, trans, model_t, uv_t, focal_px, pp)
    cost = _robust_cost(r, w, c2)
    active = np.isfinite(cost)
    for _ in range(iterations):
        if not active.any():
            break
        idx = np.flatnonzero(active)
        every = idx.size == nb  # all frames active: views instead of gathered copies

        def take(a: np.ndarray) -> np.ndarray:
            return a if every else a[idx]  # noqa: B023 - used within this iteration only

        ya, pa, ra, wa = take(y), take(p), take(r), take(w)
        jac = _jacobian(ya, pa, focal_px).reshape(idx.size, 6, -1)  # (b, 6, 2K)
        irls = wa / (1.0 + np.sum(ra**2, axis=1) / c2)  # (b, K)
        jw = (jac.reshape(idx.size, 12, -1) * irls[:, None]).reshape(idx.size, 6, -1)
        hess = jw @ np.swapaxes(jac, 1, 2)
        grad = (jw @ ra.reshape(idx.size, -1, 1))[..., 0]
        diag = np.diagonal(hess, axis1=1, axis2=2)
        damped = hess + (lam[idx, None] * np.maximum(diag, 1e-9))[..., None] * np.eye(6)
        step = -np.linalg.solve(damped, grad[..., None])[..., 0]
        predicted = -np.einsum("bi,bi->b", grad, step) - 0.5 * np.einsum("bi,bij,bj->b", step, hess, step)
        converged = predicted <= _TOL * cost[idx]  # the quadratic model promises no more progress
        new_rot = _exp_so3(step[:, :3]) @ take(rot)
        new_trans = take(trans) + step[:, 3:]
        ny, np_, nr = _residuals(new_rot, new_trans, take(model_t), take(uv_t), focal_px, pp)
        new_cost = _robust_cost(nr, wa, c2)
        better = new_cost < cost[idx]
        good = idx[better]
        if every and better.all():
            rot, trans, y, p, r = new_rot, new_trans, ny, np_, nr
        else:
            rot[good], trans[good] = new_rot[better], new_trans[better]
            y[good], p[good], r[good] = ny[better], np_[better], nr[better]
        rel = (cost[good] - new_cost[better]) / np.maximum(cost[good], 1e-12)
        cost[good] = new_cost[better]
        lam[good] = np.maximum(lam[good] / 3.0, 1e-7)
        lam[idx[~better]] *= 4.0
        active[good[rel < _TOL]] = False
        active[idx[converged]] = False
        active[idx[~better][lam[idx[~better]] > 1e6]] = False
    return rot, trans


def refine_focal_and_poses(
    focal_px: float, rot: np.ndarray, trans: np.ndarray, model: np.ndarray, uv: np.ndarray, w: np.ndarray,
    principal_point: np.ndarray, loss_scale_px: float, bounds: tuple[float, float], iterations: int = 50,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Joint LM over one shared focal and the B frames' poses (same robust cost as ``refine_poses``).

    The normal equations are block-arrow shaped (a 6x6 block per frame, coupled only through the
    focal), so each step eliminates the poses with a Schur complement: a scalar equation for the
    focal, then a batched 6x6 solve per frame. The focal is kept within ``bounds`` (px).
    Returns (focal, rotations ``(B, 3, 3)``, translations ``(B, 3)``).
    """
    pp = np.asarray(principal_point, np.float64)
    c2 = float(loss_scale_px) ** 2
    nb = rot.shape[0]
    f = float(np.clip(focal_px, *bounds))
    model_t, uv_t = _coordinate_major(model, uv)
    y, p, r = _residuals(rot, trans, model_t, uv_t, f, pp)
    cost = float(np.sum(_robust_cost(r, w, c2)))
    lam = 1e-3
    for _ in range(iterations):
        jac = _jacobian(y, p, f).reshape(nb, 6, -1)  # (B, 6, 2K)
        jf = (p[:, :2] / p[:, 2:3]).reshape(nb, -1)  # d proj / d f, (B, 2K)
        irls = np.tile(w / (1.0 + np.sum(r**2, axis=1) / c2), (1, 2))
        rf = r.reshape(nb, -1)
        jw_t = jac * irls[:, None, :]
        hess = jw_t @ np.swapaxes(jac, 1, 2)
        h_pf = jw_t @ jf[..., None]  # (B, 6, 1)
        g_p = jw_t @ rf[..., None]
        h_ff = float(np.sum(irls * jf * jf))
        g_f = float(np.sum(irls * jf * rf))
        diag = np.maximum(np.diagonal(hess, axis1=1, axis2=2), 1e-9)
        damped = hess + (lam * diag)[..., None] * np.eye(6)
        sol = np.linalg.solve(damped, np.concatenate([h_pf, g_p], axis=2))  # (B, 6, 2)
        schur = h_ff * (1.0 + lam) - float(np.sum(h_pf[..., 0] * sol[..., 0]))
        df = -(g_f - float(np.sum(h_pf[..., 0] * sol[..., 1]))) / schur
        new_f = float(np.clip(f + df, *bounds))
        step = -(sol[..., 1] + sol[..., 0] * (new_f - f))
        new_rot = _exp_so3(step[:, :3]) @ rot
        new_trans = trans + step[:, 3:]
        ny, np_, nr = _residuals(new_rot, new_trans, model_t, uv_t, new_f, pp)
        new_cost = float(np.sum(_robust_cost(nr, w, c2)))
        if new_cost < cost:
            rel = (cost - new_cost) / max(cost, 1e-12)
            f, rot, trans, y, p, r, cost = new_f, new_rot, new_trans, ny, np_, nr, new_cost
            lam = max(lam / 3.0, 1e-7)
            if rel < 1e-9:
                break
        else:
            lam *= 4.0
            if lam > 1e8:
                break
    return f, rot, trans

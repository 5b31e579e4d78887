"""Per-frame fit of expression, jaw, eyes and camera to the 2D landmarks: batched robust Levenberg-Marquardt.

The problem (unknowns, cost, priors) is ``hdtf3d.fitting.landmark_problem``; its Gauss-Newton normal
equations (exact Jacobians; ``H`` accumulated in float32) are ``hdtf3d.fitting.landmark_jacobian``.
All frames of a batch share every numpy operation; each frame has its own LM damping and keeps a step
only when its cost decreases.
"""

from __future__ import annotations

import numpy as np

from hdtf3d import threads
from hdtf3d.fitting.landmark_basis import FrameBases
from hdtf3d.fitting.landmark_jacobian import normal_equations
from hdtf3d.fitting.landmark_problem import (
    FrameState,
    Priors,
    Problem,
    apply_step,
    frame_cost,
    make_problem,
    project,
)

_TOL = 1e-4  # relative cost decrease below which a frame counts as converged
CHUNK = 64  # frames per numpy batch at most
MIN_BATCH = 8  # frames per batch at least when a short input is split (see frame_chunks)
MAX_SPLIT = 2  # batches a short input (<= CHUNK frames) is split into at most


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
    """Levenberg-Marquardt on all frames from ``state``, in batches of ``frame_chunks`` spread over the
    threads of ``hdtf3d.threads.current()`` (``fixed_camera``: the camera of ``state`` is kept, only
    expression, jaw and eyes move).

    uv (N, K, 2) detected landmarks (px), w (N, K) weights (0 = unused; every frame needs some),
    focal px, pp (2,). Returns the refined state and the per-frame cost ``(N,)``.
    """
    st = FrameState(state.rc.copy(), state.t.copy(), state.psi.copy(), state.rot.copy())
    pb = make_problem(fb, uv, w, st, focal, pp, priors, robust_scale_mm, fixed_camera)
    cost = np.empty(uv.shape[0])
    chunks = frame_chunks(uv.shape[0])

    def one(idx: np.ndarray) -> tuple[FrameState, np.ndarray]:
        return _refine(pb.take(idx), st.take(idx), iterations)

    for idx, (res, c) in zip(chunks, threads.map_ordered(one, chunks), strict=True):
        st.put(idx, res)
        cost[idx] = c
    return st, cost


def frame_chunks(n: int) -> list[np.ndarray]:
    """Frame indices ``0..n-1`` split into batches of sizes within one of each other: at most
    ``CHUNK`` frames, and short inputs into up to ``MAX_SPLIT`` batches of at least ``MIN_BATCH``
    frames so that they too spread over two threads (fewer, larger batches: the per-landmark matmul
    dispatch and numpy's per-call costs are paid per batch). The split depends on ``n`` only, never
    on the thread count: a frame's float rounding depends on the batch it is in (BLAS kernels differ
    by row count), so results stay bit-identical however many threads run the batches."""
    parts = max(-(-n // CHUNK), min(MAX_SPLIT, n // MIN_BATCH), 1)
    return [a for a in np.array_split(np.arange(n), parts) if a.size]


def _refine(pb: Problem, st: FrameState, iterations: int) -> tuple[FrameState, np.ndarray]:
    """LM of one batch of frames (in place on ``st``); returns it and the per-frame cost."""
    _, p_cur, r_cur = project(pb, st)  # kept for the current state: the next linearisation point
    cost = frame_cost(pb, st, r_cur)
    lam = np.full(cost.shape[0], 1e-3)
    active = np.isfinite(cost)
    for _ in range(iterations):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        sub, sst = pb.take(idx), st.take(idx)
        h, g = normal_equations(sub, sst, (p_cur[idx], r_cur[idx]))
        diag = np.maximum(np.diagonal(h, axis1=1, axis2=2), 1e-12)
        damped = h + (lam[idx, None] * diag)[..., None] * np.eye(h.shape[1])
        step = -np.linalg.solve(damped, g[..., None])[..., 0]
        predicted = -np.einsum("ni,ni->n", g, step) - 0.5 * np.einsum("ni,nij,nj->n", step, h, step)
        cand = apply_step(sst, step)
        _, p_new, r_new = project(sub, cand)
        new_cost = frame_cost(sub, cand, r_new)
        better = new_cost < cost[idx]
        good = idx[better]
        st.put(good, cand.take(np.flatnonzero(better)))
        p_cur[good], r_cur[good] = p_new[better], r_new[better]
        rel = (cost[good] - new_cost[better]) / np.maximum(cost[good], 1e-12)
        cost[good] = new_cost[better]
        lam[good] = np.maximum(lam[good] / 3.0, 1e-7)
        lam[idx[~better]] *= 4.0
        active[good[rel < _TOL]] = False
        active[idx[predicted <= _TOL * cost[idx]]] = False
        active[idx[~better][lam[idx[~better]] > 1e6]] = False
    return st, cost

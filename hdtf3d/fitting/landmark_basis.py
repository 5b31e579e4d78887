"""The face model restricted to its landmark embedding, as linear bases (precomputed once per clip).

With the global and neck joints at rest (the camera carries the head pose), linear blend skinning of
a FLAME-format model gives, for landmark k (barycentric over vertices u with weights b_ku),

    L_k = Lbar_k + PL_k f + sum_j (R_j - I) (Q_jk + PM_jk f),       j in (jaw, eye_left, eye_right)

    Lbar_k = sum_u b_ku v_u                  v = v_template + shapedirs beta + exprdirs psi
    Q_jk   = sum_u b_ku w_uj (v_u - J_j)     J_j = J_regressor_j v  (the joints follow beta and psi)
    f      = vec(R_j - I) over j            (27 pose-corrective features; neck's are zero)

so Lbar and Q are affine in (beta, psi) and the rotations enter only through R_j and f. This is
exactly ``FaceModel.forward`` + ``vertices_to_landmarks`` (checked in tests), for any embedding
(478 one-hot points of the demo model or FLAME's 105 barycentric points).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from hdtf3d.face_model import lbs
from hdtf3d.face_model.flame import FaceModelData
from hdtf3d.face_model.landmarks import LandmarkEmbedding
from hdtf3d.order_stats import distinct

#: joints with a fitted rotation: jaw, left eye, right eye (FLAME joint ids)
ROT_JOINTS = (2, 3, 4)


@dataclass(frozen=True)
class LandmarkBases:
    """Affine landmark bases of a model + embedding (K landmarks, S shape, E expression components).

    lbar: (K, 3, 1 + S + E) rest landmarks, column 0 the template part, then shape, then expression.
    q: (3, K, 3, 1 + S + E) per rotated joint (jaw, eye_left, eye_right), ``Q_jk`` as above.
    pl: (K, 3, 27) and pm: (3, K, 3, 27) pose-corrective bases (None when the model has none).
    rows: per rotated joint, the landmark rows it moves (indices into K).
    n_shape, n_expr: S, E.

    The grouped bases of the expression and the shape columns (``grouped_basis``) and the bases in
    ``group_order`` depend on nothing else: each is made once per object, on first use (the arrays are
    treated as read-only), not once per ``apply_shape`` / shape step / fit.
    """

    lbar: np.ndarray
    q: np.ndarray
    pl: np.ndarray | None
    pm: np.ndarray | None
    rows: tuple[np.ndarray, ...]
    n_shape: int
    n_expr: int

    @cached_property
    def expression_groups(self) -> tuple[BasisGroup, ...]:
        """``grouped_basis`` of the expression columns (``apply_shape``'s ``FrameBases.e_groups``)."""
        s = self.n_shape
        return grouped_basis(self.lbar[..., 1 + s :], self.q[..., 1 + s :], self.rows)

    @cached_property
    def shape_groups(self) -> tuple[BasisGroup, ...]:
        """``grouped_basis`` of the shape columns (the extra unknowns of the fit's shape step)."""
        s = self.n_shape
        return grouped_basis(self.lbar[..., 1 : 1 + s], self.q[..., 1 : 1 + s], self.rows)

    @cached_property
    def group_ordered(self) -> tuple[np.ndarray, LandmarkBases]:
        """``(order, permuted(self, order))`` for ``order = group_order(self.rows, K)``."""
        order = group_order(self.rows, self.lbar.shape[0])
        return order, permuted(self, order)


@dataclass(frozen=True)
class FrameBases:
    """``LandmarkBases`` with the clip shape beta applied: affine in psi only.

    l0 (K, 3), le (K, 3, E); q0 (3, K, 3), qe (3, K, 3, E); pl, pm as in LandmarkBases; e_groups
    the expression bases grouped for the Jacobians (``grouped_basis``).
    """

    l0: np.ndarray
    le: np.ndarray
    q0: np.ndarray
    qe: np.ndarray
    pl: np.ndarray | None
    pm: np.ndarray | None
    rows: tuple[np.ndarray, ...]
    e_groups: tuple[BasisGroup, ...]


def landmark_bases(data: FaceModelData, emb: LandmarkEmbedding, n_shape: int, n_expr: int) -> LandmarkBases:
    """Precompute the bases of ``data`` restricted to ``emb``'s landmarks (first n_shape / n_expr
    components)."""
    corners = data.faces[emb.face_idx]  # (K, 3) vertex ids
    bary = emb.bary  # (K, 3)
    verts = np.concatenate(
        [data.v_template[..., None], data.shapedirs[..., :n_shape], data.exprdirs[..., :n_expr]], axis=-1
    )  # (V, 3, C)
    cv = verts[corners]  # (K, 3 corners, 3, C)
    lbar = np.einsum("kc,kcxd->kxd", bary, cv)
    joints = np.einsum("jv,vxd->jxd", data.j_regressor, verts)  # (J, 3, C)
    qs, rows = [], []
    for j in ROT_JOINTS:
        bw = bary * data.lbs_weights[corners, j]  # (K, 3)
        a = bw.sum(1)
        qs.append(np.einsum("kc,kcxd->kxd", bw, cv) - a[:, None, None] * joints[j][None])
        rows.append(np.flatnonzero(np.abs(bw).sum(1) > 0))
    pl = pm = None
    if np.any(data.posedirs[9:] != 0):  # features of joints 2..4 (neck's rotation is never fitted)
        v = data.v_template.shape[0]
        pd = data.posedirs[9:].reshape(27, v, 3).transpose(1, 2, 0)  # (V, 3, 27)
        pc = pd[corners]  # (K, 3, 3, 27)
        pl = np.einsum("kc,kcxf->kxf", bary, pc)
        pm = np.stack(
            [np.einsum("kc,kcxf->kxf", bary * data.lbs_weights[corners, j], pc) for j in ROT_JOINTS]
        )
        rows = [np.union1d(r, np.flatnonzero(np.abs(pm[i]).sum((1, 2)) > 0)) for i, r in enumerate(rows)]
    return LandmarkBases(lbar, np.stack(qs), pl, pm, tuple(rows), n_shape, n_expr)


#: the bases made last, with the objects they were made from (held, so no other object takes their id)
_MADE: list[tuple[FaceModelData, LandmarkEmbedding, LandmarkBases]] = []
_MADE_KEEP = 2  #: bases kept: a process tracks with one face model (two: a test comparing models)


def shared_landmark_bases(
    data: FaceModelData, emb: LandmarkEmbedding, n_shape: int, n_expr: int
) -> LandmarkBases:
    """``landmark_bases``, made once per process for the same ``data`` and ``emb`` objects and sizes
    (a process that tracks several clips: ``track_clip`` called in a loop, the benchmarks; a ``dataset``
    clip runs in a fresh child, which makes them once), with every grouping the fit uses made now
    (``group_ordered`` and the expression and shape groups of both orders) and every array of them
    read-only: they are shared by every clip's fit, and a write to one raises instead of leaking
    into the next clip."""
    for d, e, bases in _MADE:
        if d is data and e is emb and (bases.n_shape, bases.n_expr) == (n_shape, n_expr):
            return bases
    bases = landmark_bases(data, emb, n_shape, n_expr)
    ordered = bases.group_ordered[1]
    for b in (bases, ordered):
        _read_only(b.lbar, b.q, b.pl, b.pm, *b.rows)
        for group in (*b.expression_groups, *b.shape_groups):
            _read_only(group.ids, group.stack, group.stack32)
    _read_only(bases.group_ordered[0])
    _MADE.insert(0, (data, emb, bases))
    del _MADE[_MADE_KEEP:]
    return bases


def _read_only(*arrays: np.ndarray | None) -> None:
    for array in arrays:
        if array is not None:
            array.flags.writeable = False


def group_order(rows: tuple[np.ndarray, ...], k: int) -> np.ndarray:
    """The permutation ``(K,)`` that makes the landmarks of each ``grouped_basis`` group contiguous."""
    return np.argsort(_joint_sets(rows, k), kind="stable")


def _joint_sets(rows: tuple[np.ndarray, ...], k: int) -> np.ndarray:
    """Per landmark ``(K,)`` the set of rotated joints that move it, as a bit mask (bit j: ``rows[j]``)."""
    key = np.zeros(k, np.int64)
    for j, idx in enumerate(rows):
        key[idx] |= 1 << j
    return key


def permuted(b: LandmarkBases, order: np.ndarray) -> LandmarkBases:
    """``b`` with its landmarks in ``order`` (``(K,)`` permutation): landmark i of the result is
    landmark ``order[i]`` of ``b``."""
    inv = np.empty_like(order)
    inv[order] = np.arange(order.size)
    return LandmarkBases(
        b.lbar[order], b.q[:, order], None if b.pl is None else b.pl[order],
        None if b.pm is None else b.pm[:, order], tuple(np.sort(inv[r]) for r in b.rows), b.n_shape, b.n_expr,
    )  # fmt: skip


def apply_shape(b: LandmarkBases, beta: np.ndarray) -> FrameBases:
    """Fix the clip shape ``beta (S,)``: the bases become affine in psi only."""
    s = b.n_shape
    beta = np.asarray(beta, np.float64).reshape(s)
    l0 = b.lbar[..., 0] + b.lbar[..., 1 : 1 + s] @ beta
    q0 = b.q[..., 0] + b.q[..., 1 : 1 + s] @ beta
    le, qe = b.lbar[..., 1 + s :], b.q[..., 1 + s :]
    return FrameBases(l0, le, q0, qe, b.pl, b.pm, b.rows, b.expression_groups)


@dataclass(frozen=True)
class BasisGroup:
    """Landmarks ``ids (Kg,)`` moved by the same rotated joints ``joints`` (indices into ROT_JOINTS) and
    their linear basis stacked ``stack (Kg, 3 + 3 len(joints), C)``: the rest part ``lbar_k``, then
    ``q_jk`` per joint. The rows ``[A_k, A_k (R_j - I) ...]`` of a landmark times its stack are the
    basis' image Jacobian (``hdtf3d.fitting.landmark_jacobian``)."""

    ids: np.ndarray
    joints: tuple[int, ...]
    stack: np.ndarray
    stack32: np.ndarray  #: ``stack`` in float32, for the float32 products of ``H``


def grouped_basis(lbar: np.ndarray, q: np.ndarray, rows: tuple[np.ndarray, ...]) -> tuple[BasisGroup, ...]:
    """``lbar (K, 3, C)`` rest part and ``q (3, K, 3, C)`` per-joint part (``rows[j]``: the landmarks
    joint j moves) -> one ``BasisGroup`` per set of moving joints, in increasing order of that set."""
    key = _joint_sets(rows, lbar.shape[0])
    groups = []
    for value in distinct(key).tolist():
        ids = np.flatnonzero(key == value)  # a contiguous range in ``group_order``
        joints = tuple(j for j in range(len(rows)) if value >> j & 1)
        stack = np.ascontiguousarray(np.concatenate([lbar[ids]] + [q[j, ids] for j in joints], axis=1))
        groups.append(BasisGroup(ids, joints, stack, stack.astype(np.float32)))
    return tuple(groups)


def pose_features(rot: np.ndarray) -> np.ndarray:
    """``rot (N, 3, 3, 3)`` (jaw, eye_left, eye_right matrices) -> pose-corrective features ``(N, 27)``."""
    return (rot - np.eye(3)).reshape(rot.shape[0], 27)


def landmarks(fb: FrameBases, psi: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Posed model-space landmarks ``(N, K, 3)`` for ``psi (N, E)`` and joint rotations
    ``rot (N, 3, 3, 3)`` (jaw, eye_left, eye_right)."""
    k, e = fb.l0.shape[0], psi.shape[1]
    out = fb.l0 + (psi @ fb.le.reshape(k * 3, e).T).reshape(psi.shape[0], k, 3)
    feat = pose_features(rot) if fb.pl is not None else None
    if feat is not None and fb.pl is not None:
        out = out + np.einsum("kxf,nf->nkx", fb.pl, feat)
    for i, idx in enumerate(fb.rows):
        u = rest_offsets(fb, i, idx, psi, feat)
        out[:, idx] += u @ np.swapaxes(rot[:, i] - np.eye(3), 1, 2)
    return out


def rest_offsets(
    fb: FrameBases, i: int, idx: np.ndarray, psi: np.ndarray, feat: np.ndarray | None
) -> np.ndarray:
    """``Q_jk + PM_jk f`` of rotated joint ``i`` on landmark rows ``idx``: ``(N, len(idx), 3)``."""
    qe = fb.qe[i, idx]
    u = fb.q0[i, idx][None] + (psi @ qe.reshape(-1, qe.shape[-1]).T).reshape(psi.shape[0], len(idx), 3)
    if feat is not None and fb.pm is not None:
        u = u + np.einsum("kxf,nf->nkx", fb.pm[i, idx], feat)
    return u


def joint_rotations(jaw: np.ndarray, eye_left: np.ndarray, eye_right: np.ndarray) -> np.ndarray:
    """Axis-angle ``(N, 3)`` each -> the ``rot (N, 3, 3, 3)`` argument of ``landmarks``."""
    return np.stack([lbs.rodrigues(np.asarray(x, np.float64)) for x in (jaw, eye_left, eye_right)], 1)

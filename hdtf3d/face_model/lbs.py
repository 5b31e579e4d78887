"""Pure linear-blend-skinning functions (smplx style), written once for numpy and torch.

Every function takes either numpy arrays or torch tensors (never a mix) and returns the same kind:
the array namespace is picked from the first argument, so the numpy path never imports torch and the
torch path stays differentiable. Shapes: B batch, V vertices, J joints, S blend-shape components.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

Array = Any  # np.ndarray or torch.Tensor; each function returns the kind it was given

_SMALL_ANGLE2 = 1e-12  # below this squared angle Rodrigues uses its Taylor series


def _xp(x: Array) -> ModuleType:
    """The array namespace (numpy or torch) of ``x``."""
    if isinstance(x, np.ndarray):
        return np
    if type(x).__module__.startswith("torch"):
        import torch

        return torch
    raise TypeError(f"expected a numpy array or a torch tensor, got {type(x).__name__}")


def _eye(xp: ModuleType, n: int, like: Array) -> Array:
    """Identity ``(n, n)`` with the dtype (and device) of ``like``."""
    if xp is np:
        return np.eye(n, dtype=like.dtype)
    return xp.eye(n, dtype=like.dtype, device=like.device)


def skew(v: Array) -> Array:
    """Cross-product matrices: ``v (..., 3) -> (..., 3, 3)`` with ``skew(v) @ w == cross(v, w)``."""
    xp = _xp(v)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = xp.zeros_like(x)
    rows = [xp.stack([o, -z, y], -1), xp.stack([z, o, -x], -1), xp.stack([-y, x, o], -1)]
    return xp.stack(rows, -2)


def rodrigues(rot_vecs: Array) -> Array:
    """Axis-angle to rotation matrices: ``rot_vecs (..., 3) -> (..., 3, 3)``.

    ``R = I + a K + b K^2`` with ``K = skew(r)``, ``a = sin(t)/t``, ``b = (1 - cos t)/t^2``, ``t = |r|``.
    Small angles use the Taylor series of a and b, so ``R(0)`` is exactly the identity and the
    gradient is finite everywhere (no ``|r| + eps`` bias).
    """
    xp = _xp(rot_vecs)
    t2 = (rot_vecs * rot_vecs).sum(-1)
    small = t2 < _SMALL_ANGLE2
    t = xp.sqrt(xp.where(small, xp.ones_like(t2), t2))
    a = xp.where(small, 1.0 - t2 / 6.0, xp.sin(t) / t)
    b = xp.where(small, 0.5 - t2 / 24.0, (1.0 - xp.cos(t)) / (t * t))
    k = skew(rot_vecs)
    return _eye(xp, 3, rot_vecs) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def blend_shapes(coeffs: Array, dirs: Array) -> Array:
    """Blend-shape offsets: ``coeffs (B, S)``, ``dirs (V, 3, S)`` -> ``(B, V, 3)``."""
    return _xp(coeffs).einsum("bs,vks->bvk", coeffs, dirs)


def vertices2joints(j_regressor: Array, vertices: Array) -> Array:
    """Joint locations: ``j_regressor (J, V)``, ``vertices (B, V, 3)`` -> ``(B, J, 3)``."""
    return _xp(vertices).einsum("jv,bvk->bjk", j_regressor, vertices)


def pose_feature(rot_mats: Array) -> Array:
    """Pose-corrective feature: ``rot_mats (B, J, 3, 3)`` -> ``(B, (J-1)*9)`` = ``R[1:] - I`` flattened."""
    xp = _xp(rot_mats)
    b = rot_mats.shape[0]
    return (rot_mats[:, 1:] - _eye(xp, 3, rot_mats)).reshape(b, -1)


def _homogeneous(rot: Array, trans: Array) -> Array:
    """``rot (..., 3, 3)``, ``trans (..., 3)`` -> 4x4 transforms ``(..., 4, 4)``."""
    xp = _xp(rot)
    top = xp.concatenate([rot, trans[..., None]], axis=-1)
    bottom = xp.zeros_like(top[..., :1, :])
    bottom = xp.concatenate([bottom[..., :3], xp.ones_like(bottom[..., 3:])], axis=-1)
    return xp.concatenate([top, bottom], axis=-2)


def batch_rigid_transform(rot_mats: Array, joints: Array, parents: np.ndarray) -> tuple[Array, Array]:
    """Forward kinematics along the chain.

    Args:
        rot_mats: ``(B, J, 3, 3)`` local joint rotations.
        joints: ``(B, J, 3)`` rest-pose joint locations.
        parents: ``(J,)`` int, ``parents[0] == -1`` and ``parents[j] < j``.
    Returns:
        posed_joints ``(B, J, 3)`` and the skinning transforms ``(B, J, 4, 4)`` that map rest-pose
        points to posed points (the world transform of each joint composed with the inverse of its
        rest-pose translation).
    """
    xp = _xp(rot_mats)
    rel = [joints[:, 0]] + [joints[:, j] - joints[:, int(parents[j])] for j in range(1, joints.shape[1])]
    local = _homogeneous(rot_mats, xp.stack(rel, 1))
    chain = [local[:, 0]]
    for j in range(1, joints.shape[1]):
        chain.append(chain[int(parents[j])] @ local[:, j])
    world = xp.stack(chain, 1)
    posed_joints = world[..., :3, 3]
    offset = (world[..., :3, :3] @ joints[..., None])[..., 0]
    skin = _homogeneous(world[..., :3, :3], posed_joints - offset)
    return posed_joints, skin


def lbs(
    coeffs: Array,
    pose: Array,
    v_template: Array,
    dirs: Array,
    posedirs: Array,
    j_regressor: Array,
    parents: np.ndarray,
    lbs_weights: Array,
) -> tuple[Array, Array]:
    """Blend shapes, pose correctives and linear blend skinning.

    Args:
        coeffs: ``(B, S)`` shape and expression coefficients, concatenated like ``dirs``.
        pose: ``(B, J*3)`` axis-angle rotation of every joint (root first).
        v_template: ``(V, 3)`` rest template.
        dirs: ``(V, 3, S)`` shape and expression bases, concatenated.
        posedirs: ``((J-1)*9, V*3)`` pose-corrective basis (smplx layout).
        j_regressor: ``(J, V)`` joint regressor.
        parents: ``(J,)`` kinematic tree.
        lbs_weights: ``(V, J)`` skinning weights.
    Returns:
        vertices ``(B, V, 3)`` and posed joints ``(B, J, 3)``.
    """
    xp = _xp(coeffs)
    b, v = coeffs.shape[0], v_template.shape[0]
    v_shaped = v_template[None] + blend_shapes(coeffs, dirs)
    joints = vertices2joints(j_regressor, v_shaped)
    rot_mats = rodrigues(pose.reshape(b, -1, 3))
    v_posed = v_shaped + (pose_feature(rot_mats) @ posedirs).reshape(b, v, 3)
    posed_joints, skin = batch_rigid_transform(rot_mats, joints, parents)
    per_vertex = xp.einsum("vj,bjkl->bvkl", lbs_weights, skin)
    verts = (per_vertex[..., :3, :3] @ v_posed[..., None])[..., 0] + per_vertex[..., :3, 3]
    return verts, posed_joints

"""Axis-angle <-> rotation matrix conversions of the camera fit, in numpy (no scipy import).

The same arithmetic as ``scipy.spatial.transform.Rotation`` (``from_rotvec(...).as_matrix()`` and
``from_matrix(...).as_rotvec()``, scipy 1.17), operation for operation and through unit quaternions, so
the fitted values, and the shards' bytes, are those scipy gives where numpy's sin/cos/arctan2 are the C
library's (to ~1 ulp on CPUs where numpy uses its own AVX-512 routines, numpy#23523). Importing
``scipy.spatial`` cost ~0.37 s of every ``hdtf3d track`` process for four conversions per clip. Tested
against known rotations and against scipy itself (``tests/fitting/test_rotations.py``).
"""

from __future__ import annotations

import numpy as np

SMALL_ANGLE = 1e-3  #: at or below this angle (rad) both directions use scipy's Taylor series


def _quat_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Axis-angle ``(N, 3)`` -> unit quaternions ``(N, 4)`` (x, y, z, w)."""
    x, y, z = rotvec[:, 0], rotvec[:, 1], rotvec[:, 2]
    angle = np.sqrt(x * x + y * y + z * z)
    small = angle <= SMALL_ANGLE
    angle2 = angle * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(small, 0.5 - angle2 / 48 + angle2 * angle2 / 3840, np.sin(angle / 2) / angle)
    return np.stack([scale * x, scale * y, scale * z, np.cos(angle / 2)], axis=-1)


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Axis-angle ``(N, 3)`` (angle = norm, radians) -> rotation matrices ``(N, 3, 3)`` (float64)."""
    q = _quat_from_rotvec(np.asarray(rotvec, np.float64).reshape(-1, 3))
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    rows = [x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw),
            2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw),
            2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2]  # fmt: skip
    return np.stack(rows, axis=-1).reshape(-1, 3, 3)


def _orthogonal(matrix: np.ndarray) -> np.ndarray:
    """``matrix (N, 3, 3)`` with each non-orthogonal one (Gramian off the identity by more than 1e-12)
    replaced by its nearest rotation ``U Vt``; ValueError for a non-positive determinant (as scipy)."""
    det = np.linalg.det(matrix)
    if (det <= 0).any():
        raise ValueError("non-positive determinant (a left-handed or null frame) in a rotation matrix")
    gram = matrix @ np.swapaxes(matrix, -1, -2)
    off = ~np.isclose(gram, np.eye(3), rtol=1e-5, atol=1e-12).all(axis=(-2, -1))
    if off.any():
        matrix = matrix.copy()
        u, _, vt = np.linalg.svd(matrix[off], full_matrices=False)
        matrix[off] = u @ vt
    return matrix


def _quat_from_matrix(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` -> unit quaternions ``(N, 4)`` (Markley's largest-diagonal choice)."""
    m = matrix
    trace = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    choice = np.argmax(np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], trace], axis=-1), axis=-1)
    quat = np.empty((m.shape[0], 4))
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        sel = choice == i
        quat[sel, i] = 1 - trace[sel] + 2 * m[sel, i, i]
        quat[sel, j] = m[sel, j, i] + m[sel, i, j]
        quat[sel, k] = m[sel, k, i] + m[sel, i, k]
        quat[sel, 3] = m[sel, k, j] - m[sel, j, k]
    sel = choice == 3
    quat[sel, 0] = m[sel, 2, 1] - m[sel, 1, 2]
    quat[sel, 1] = m[sel, 0, 2] - m[sel, 2, 0]
    quat[sel, 2] = m[sel, 1, 0] - m[sel, 0, 1]
    quat[sel, 3] = 1 + trace[sel]
    x, y, z, w = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    return quat / norm[:, None]


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` -> axis-angle ``(N, 3)`` (angle in [0, pi], float64). Each matrix
    is first made orthogonal where it is not (nearest rotation), as scipy does."""
    q = _quat_from_matrix(_orthogonal(np.asarray(matrix, np.float64).reshape(-1, 3, 3)))
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    flip = (w < 0) | ((w == 0) & ((x < 0) | ((x == 0) & ((y < 0) | ((y == 0) & (z < 0))))))
    q = np.where(flip[:, None], -q, q)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    angle = 2 * np.arctan2(np.sqrt(x * x + y * y + z * z), w)
    small = angle <= SMALL_ANGLE
    angle2 = angle * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(small, 2 + angle2 / 12 + 7 * angle2 * angle2 / 2880, angle / np.sin(angle / 2.0))
    return scale[:, None] * q[:, :3]

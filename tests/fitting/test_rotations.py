"""hdtf3d.fitting.rotations: axis-angle <-> matrix without scipy.

Recovery of known rotations (tolerance 1e-12 rad / 1e-12 per matrix entry: float64 round-off of a few
operations), and the exact values scipy's ``Rotation`` gives (what keeps the shards' bytes unchanged).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdtf3d.fitting.rotations import SMALL_ANGLE, matrix_to_rotvec, rotvec_to_matrix

TOL = 1e-12


def _about(axis: int, angle: float) -> np.ndarray:
    """The rotation by ``angle`` about coordinate axis ``axis`` (right-handed), written out."""
    c, s = math.cos(angle), math.sin(angle)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


@pytest.mark.parametrize("angle", [0.0, 1e-7, SMALL_ANGLE, 0.3, math.pi / 2, 2.5, math.pi - 1e-6])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_known_rotations_about_each_axis(axis: int, angle: float) -> None:
    rotvec = np.zeros((1, 3))
    rotvec[0, axis] = angle
    expected = _about(axis, angle)
    assert np.abs(rotvec_to_matrix(rotvec)[0] - expected).max() < TOL
    assert np.abs(matrix_to_rotvec(expected[None]) - rotvec).max() < TOL


def test_half_turns_and_the_identity() -> None:
    mats = np.stack([np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])])
    expected = np.array([[0, 0, 0], [math.pi, 0, 0], [0, math.pi, 0], [0, 0, math.pi]])
    assert np.abs(matrix_to_rotvec(mats) - expected).max() < TOL


def test_round_trip_and_orthogonality_of_random_rotations() -> None:
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(2000, 3))
    rotvec = axes / np.linalg.norm(axes, axis=1, keepdims=True) * rng.uniform(0, math.pi - 1e-3, (2000, 1))
    mats = rotvec_to_matrix(rotvec)
    assert np.abs(mats @ np.swapaxes(mats, 1, 2) - np.eye(3)).max() < TOL
    assert np.abs(np.linalg.det(mats) - 1).max() < TOL
    assert np.abs(matrix_to_rotvec(mats) - rotvec).max() < 1e-9  # near pi the axis is ill-conditioned


def test_a_nearly_orthogonal_matrix_becomes_its_nearest_rotation() -> None:
    m = _about(2, 0.7) + 1e-7 * np.array([[0.0, 1, 0], [0, 0, 0], [0, 0, 1]])
    assert np.abs(matrix_to_rotvec(m[None]) - [0, 0, 0.7]).max() < 1e-6
    with pytest.raises(ValueError, match="determinant"):
        matrix_to_rotvec(np.diag([1.0, 1, -1])[None])


def test_same_values_as_scipy_to_a_few_ulp() -> None:
    """Bit-equal where numpy's and the C library's sin/cos/arctan2 agree (AVX2 here); numpy's AVX-512
    routines differ from libm by about 1 ulp (numpy#23523), so the bar is 4 ulp of 1, not bits."""
    from scipy.spatial.transform import Rotation

    tol = 4 * np.finfo(np.float64).eps

    rng = np.random.default_rng(1)
    parts = []
    for scale in (1e-8, 5e-4, SMALL_ANGLE, 2e-3, 1.0, math.pi):
        axes = rng.normal(size=(5000, 3))
        parts.append(axes / np.linalg.norm(axes, axis=1, keepdims=True) * rng.uniform(0, scale, (5000, 1)))
    rotvec = np.concatenate(parts)
    mats = Rotation.from_rotvec(rotvec).as_matrix()
    np.testing.assert_allclose(rotvec_to_matrix(rotvec), mats, rtol=tol, atol=tol)
    flip = np.diag([1.0, -1, -1])  # as the camera fit calls it: F @ R
    for m in (mats, flip @ mats @ flip, mats + rng.normal(scale=1e-9, size=mats.shape)):
        want = Rotation.from_matrix(m).as_rotvec()
        np.testing.assert_allclose(matrix_to_rotvec(m), want, rtol=tol, atol=tol)

"""Resampling to a target fps on synthetic tracks with known answers, and the split at unusable frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from hdtf3d.export.resample import Resampler, frame_count, usable_runs


def test_usable_runs() -> None:
    ok = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1], bool)
    assert usable_runs(ok) == [(0, 2), (4, 5), (6, 9)]
    assert usable_runs(np.zeros(3, bool)) == [] and usable_runs(np.ones(4, bool)) == [(0, 4)]


def test_frame_count_keeps_duration() -> None:
    assert frame_count(2.0, 25) == 50 and frame_count(2.0, 60) == 120 and frame_count(1.01, 30) == 30
    assert frame_count(0.001, 25) == 1


def test_rotation_at_constant_angular_velocity_is_recovered() -> None:
    """A head turning at 1.3 rad/s about a fixed tilted axis, tracked at 25 fps, resampled to 60 fps:
    geodesic interpolation reproduces the true rotation (error < 1e-9 rad); componentwise linear
    interpolation of the axis-angle vector would not be exact for a rotation composed with an offset."""
    axis = np.array([0.3, 0.9, 0.3]) / np.linalg.norm([0.3, 0.9, 0.3])
    offset = Rotation.from_rotvec([0.2, -0.4, 0.1])

    def truth(t: np.ndarray) -> np.ndarray:
        return (offset * Rotation.from_rotvec(np.outer(1.3 * t, axis))).as_rotvec()

    src = np.arange(50) / 25.0
    out = np.arange(118) / 60.0  # inside the source span
    rs = Resampler.between(src, out)
    got = rs.rotations(truth(src))
    err = (Rotation.from_rotvec(got) * Rotation.from_rotvec(truth(out)).inv()).magnitude()
    assert err.max() < 1e-9
    ref = Slerp(src, Rotation.from_rotvec(truth(src)))(out).as_rotvec()  # scipy's Slerp agrees
    assert np.abs(got - ref).max() < 1e-9
    linear = rs.linear(truth(src))
    lin_err = (Rotation.from_rotvec(linear) * Rotation.from_rotvec(truth(out)).inv()).magnitude()
    assert lin_err.max() > 1e-5  # what Slerp avoids (28 µrad here; more for faster turns)


def test_linear_values_vfr_and_native_copy() -> None:
    rng = np.random.default_rng(3)
    src = np.cumsum(rng.uniform(0.03, 0.05, 40))  # variable frame rate
    values = np.stack([2.0 * src + 1.0, -src], 1)  # linear in time: exact under linear interpolation
    out = np.linspace(src[0], src[-1], 97)
    got = Resampler.between(src, out).linear(values)
    np.testing.assert_allclose(got, np.stack([2.0 * out + 1.0, -out], 1), atol=1e-12)
    f32 = rng.normal(size=(40, 5)).astype(np.float32)
    rs = Resampler.between(src, src + 1e-9)  # the native times: a copy, bit for bit
    assert np.array_equal(rs.linear(f32), f32) and np.array_equal(rs.rotations(f32[:, :3]), f32[:, :3])


def test_flags_and_hold_at_the_end() -> None:
    src = np.array([0.0, 0.04, 0.08])
    rs = Resampler.between(src, np.array([0.0, 0.02, 0.04, 0.1, 0.119]))
    assert rs.weight[1] == pytest.approx(0.5) and rs.weight[3] == 0.0 and rs.left[3] == 2  # held
    interp, found = np.array([False, True, False]), np.array([True, False, True])
    assert rs.any_of(interp).tolist() == [False, True, True, False, False]
    assert rs.all_of(found).tolist() == [True, False, False, True, True]
    with pytest.raises(ValueError):
        Resampler.between(np.array([0.0, 0.0]), src)

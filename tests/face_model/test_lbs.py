"""LBS maths: Rodrigues, a hand-computed two-joint chain, numpy == torch, gradcheck."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from hdtf3d.face_model import lbs
from hdtf3d.face_model.flame import FaceModel, FaceModelData
from hdtf3d.face_model.torch_model import FaceModelTorch


def test_rodrigues_matches_scipy_and_is_exact_at_zero() -> None:
    rng = np.random.default_rng(1)
    r = np.vstack([np.zeros(3), 1e-9 * np.ones(3), rng.normal(size=(20, 3))])
    ref = Rotation.from_rotvec(r).as_matrix()
    np.testing.assert_allclose(lbs.rodrigues(r), ref, atol=1e-12)
    assert np.array_equal(lbs.rodrigues(np.zeros(3)), np.eye(3))


def test_two_joint_chain_by_hand() -> None:
    """Root at the origin, child at (1,0,0); child rotates 90 deg about z, root translated nowhere."""
    v_template = np.array([[2.0, 0.0, 0.0], [0.5, 0.0, 0.0]])  # vertex 0 -> child, vertex 1 -> half/half
    weights = np.array([[0.0, 1.0], [0.5, 0.5]])
    j_reg = np.array([[1 / 3, -4 / 3], [0.5, 0.0]])  # root = v0/3 - 4 v1/3 = 0, child = v0/2 = (1,0,0)
    pose = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2]])
    verts, joints = lbs.lbs(
        np.zeros((1, 0)),
        pose,
        v_template,
        np.zeros((2, 3, 0)),
        np.zeros((9, 6)),
        j_reg,
        np.array([-1, 0]),
        weights,
    )
    np.testing.assert_allclose(joints[0], [[0, 0, 0], [1, 0, 0]], atol=1e-12)
    # vertex 0: child rotation about (1,0,0): (2,0,0) -> (1,1,0)
    np.testing.assert_allclose(verts[0, 0], [1.0, 1.0, 0.0], atol=1e-12)
    # vertex 1: average of identity (0.5,0,0) and child transform of (0.5,0,0) = (1,-0.5,0)
    np.testing.assert_allclose(verts[0, 1], [0.75, -0.25, 0.0], atol=1e-12)


def test_root_rotation_rotates_everything_about_the_root(tiny: FaceModelData) -> None:
    m = FaceModel(tiny)
    r = np.array([[0.1, -0.4, 0.3]])
    out = m.forward(pose_global=r)
    rest = m.forward()
    root = rest.joints[0, 0]
    expected = (rest.vertices[0] - root) @ Rotation.from_rotvec(r[0]).as_matrix().T + root
    np.testing.assert_allclose(out.vertices[0], expected, atol=1e-12)


def _random_inputs(rng: np.random.Generator, b: int = 3) -> dict[str, np.ndarray]:
    return {
        "shape": rng.normal(size=(b, 100)),
        "expression": rng.normal(size=(b, 50)),
        "pose_global": rng.normal(size=(b, 3)) * 0.3,
        "pose_neck": rng.normal(size=(b, 3)) * 0.3,
        "pose_jaw": rng.normal(size=(b, 3)) * 0.3,
        "pose_eye_left": rng.normal(size=(b, 3)) * 0.3,
        "pose_eye_right": rng.normal(size=(b, 3)) * 0.3,
    }


def test_numpy_equals_torch_float64(tiny: FaceModelData) -> None:
    inputs = _random_inputs(np.random.default_rng(2))
    ref = FaceModel(tiny).forward(**inputs)
    tm = FaceModelTorch(tiny, dtype=torch.float64)
    out = tm(**{k: torch.from_numpy(v) for k, v in inputs.items()})
    assert np.abs(out.vertices.numpy() - ref.vertices).max() <= 1e-8
    assert np.abs(out.joints.numpy() - ref.joints).max() <= 1e-8


def test_torch_gradcheck(tiny: FaceModelData) -> None:
    tm = FaceModelTorch(tiny, n_shape=4, n_expr=3, dtype=torch.float64)
    rng = np.random.default_rng(3)
    args = tuple(torch.tensor(rng.normal(size=(2, n)) * 0.3, requires_grad=True) for n in (4, 3, 3, 3, 3))

    def f(shape, expr, glob, neck, jaw):  # type: ignore[no-untyped-def]
        return tm(shape=shape, expression=expr, pose_global=glob, pose_neck=neck, pose_jaw=jaw).vertices

    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-6)
    zero = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)  # Taylor branch at |r| = 0
    assert torch.autograd.gradcheck(lambda r: tm(pose_jaw=r).vertices, (zero,), eps=1e-6, atol=1e-6)


def test_zero_params_and_padding(tiny: FaceModelData) -> None:
    m = FaceModel(tiny)
    np.testing.assert_allclose(m.forward().vertices[0], tiny.v_template, rtol=0, atol=1e-15)
    short = np.random.default_rng(4).normal(size=(2, 10))
    padded = np.pad(short, ((0, 0), (0, 90)))
    np.testing.assert_array_equal(m.forward(shape=short).vertices, m.forward(shape=padded).vertices)

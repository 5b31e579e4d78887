"""The committed demo face model: loads, validates, rebuilds to the committed arrays, behaves anatomically."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hdtf3d.face_model import demo as demo_build
from hdtf3d.face_model.demo import build_demo_face_model
from hdtf3d.face_model.flame import FaceModel, FaceModelData, load_face_model
from hdtf3d.face_model.landmarks import LandmarkEmbedding, load_mediapipe_embedding, vertices_to_landmarks

REPO = Path(__file__).resolve().parents[2]
DEMO_DIR = REPO / "hdtf3d" / "assets" / "demo" / "face_model"
OBJ = REPO / "hdtf3d" / "assets" / "demo" / "mediapipe" / "canonical_face_model.obj"


@pytest.fixture(scope="module")
def demo() -> FaceModelData:
    return load_face_model(DEMO_DIR / "demo_face_model.npz")


@pytest.fixture(scope="module")
def demo_emb() -> LandmarkEmbedding:
    return load_mediapipe_embedding(DEMO_DIR / "demo_mediapipe_embedding.npz")


#: float arrays of a rebuild agree with the committed ones to this fraction of each array's peak |value|
#: (1e-6: ~16 float32 ulps at the peak, 2 nm on the 2 mm mouth fields)
REBUILD_RTOL_OF_PEAK = 1e-6


def _assert_same_arrays(built: Path, committed: Path) -> None:
    """Same keys, dtypes and shapes; integer and string arrays (faces, kinematic tree, landmark ids,
    ``meta``) equal; float arrays within ``REBUILD_RTOL_OF_PEAK`` of the committed array's peak."""
    with np.load(built) as a, np.load(committed) as b:
        assert sorted(a.files) == sorted(b.files), committed.name
        for key in b.files:
            x, y = a[key], b[key]
            assert (x.dtype, x.shape) == (y.dtype, y.shape), f"{committed.name}:{key}"
            if np.issubdtype(y.dtype, np.floating):
                atol = REBUILD_RTOL_OF_PEAK * float(np.abs(y).max(initial=0.0))
                np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=f"{committed.name}:{key}")
            else:
                np.testing.assert_array_equal(x, y, err_msg=f"{committed.name}:{key}")


def test_committed_files_are_the_shipped_ones() -> None:
    """The checksum of each file as shipped is the one the bundled asset manifest records (and the
    registry verifies): the committed bytes themselves never change silently."""
    manifest = json.loads((DEMO_DIR.parent / "manifest.json").read_text())["assets"]
    for asset_id in ("face_model", "mediapipe_embedding"):
        entry = manifest[asset_id]
        digest = hashlib.sha256((DEMO_DIR.parent / entry["file"]).read_bytes()).hexdigest()
        assert digest == entry["sha256"], asset_id


def test_committed_files_rebuild_to_the_same_arrays(tmp_path: Path) -> None:
    """The build is compared as arrays with a stated tolerance, not byte for byte, because it cannot be
    bit-stable across CPUs: numpy (SIMD exp/cos per instruction set) and OpenBLAS (kernels chosen per
    CPU: Haswell, SkylakeX, Sapphire Rapids ...) round float64 sums differently, and storing in float32
    (or any rounding to a fixed precision) flips a last bit wherever a value lies that close to a
    rounding boundary: the AVX2-built file differed from an AVX-512 rebuild at one byte. What does hold
    on every CPU: the same fields are kept (``test_rebuild_is_insensitive_to_rounding``), every float
    within ``REBUILD_RTOL_OF_PEAK`` of its array's peak, every integer, string and shape exactly."""
    for p in build_demo_face_model(OBJ, tmp_path):
        _assert_same_arrays(p, DEMO_DIR / p.name)


def test_rebuild_is_insensitive_to_rounding(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Another CPU's rounding, emulated: every field the build derives with transcendental functions
    (cosine fields, Gaussian windows: numpy's SIMD cos/exp differ by instruction set) and the joint
    regressor (a BLAS solve) moved by relative 1e-15 (a few float64 ulps, more than a reordered sum's
    error). The rebuild stays within the tolerance and Gram-Schmidt keeps the same fields: its kept /
    dropped residual ratios are >= 1.5e-2 / <= 1e-16 around the 1e-6 threshold. (The skinning weights
    need no such check: their one discontinuity, the hinge angle of the ear vertices 93/323, sits at
    an exact 0 - 0 that every CPU computes exactly.)"""
    rng = np.random.default_rng(0)

    def jitter(fn):  # type: ignore[no-untyped-def]
        def wrapped(*args, **kwargs):  # type: ignore[no-untyped-def]
            out = fn(*args, **kwargs)
            if isinstance(out, list):
                return [f * (1.0 + 1e-15 * rng.standard_normal(f.shape)) for f in out]
            return out * (1.0 + 1e-15 * rng.standard_normal(out.shape))

        return wrapped

    for name in ("_cosine_fields", "_gauss", "joint_regressor"):
        monkeypatch.setattr(demo_build, name, jitter(getattr(demo_build, name)))
    for p in demo_build.build_demo_face_model(OBJ, tmp_path):
        built = np.load(p)
        with np.load(DEMO_DIR / p.name) as committed:
            if p.name == "demo_face_model.npz":  # the jitter reached the stored values
                assert not np.array_equal(built["shapedirs"], committed["shapedirs"])
        built.close()
        _assert_same_arrays(p, DEMO_DIR / p.name)


def test_demo_metadata_and_sizes(demo: FaceModelData) -> None:
    assert demo.is_demo and demo.name == "hdtf3d-demo-face-model"
    with np.load(DEMO_DIR / "demo_face_model.npz") as npz:
        meta = json.loads(str(npz["meta"]))
    assert "NOT FLAME" in meta["not_flame"] and meta["licence"] == "Apache-2.0"
    assert demo.v_template.shape == (478, 3) and demo.faces.shape == (906, 3)
    assert demo.shapedirs.shape == (478, 3, 300) and demo.exprdirs.shape == (478, 3, 100)
    # metres, x = subject's left (MediaPipe 263 is the left eye's outer corner), y up, z out
    v = demo.v_template
    assert 0.15 < v[10, 1] - v[152, 1] < 0.20  # forehead-to-chin height
    assert v[263, 0] > 0 > v[33, 0] and v[10, 1] > v[152, 1] and v[4, 2] == v[:, 2].max()


def test_identity_embedding(demo: FaceModelData, demo_emb: LandmarkEmbedding) -> None:
    np.testing.assert_array_equal(demo_emb.landmark_ids, np.arange(478))
    rng = np.random.default_rng(0)
    out = FaceModel(demo).forward(expression=rng.normal(size=(2, 50)), pose_jaw=np.array([[0.2, 0, 0]] * 2))
    lmk = vertices_to_landmarks(out.vertices, demo.faces, demo_emb)
    np.testing.assert_allclose(lmk, out.vertices, atol=1e-12)


def test_joints_are_anatomical(demo: FaceModelData) -> None:
    j = FaceModel(demo).forward().joints[0]
    v = demo.v_template
    np.testing.assert_allclose(j[3], v[473] - [0, 0, 0.012], atol=1e-9)  # left eye behind left iris
    np.testing.assert_allclose(j[4], v[468] - [0, 0, 0.012], atol=1e-9)
    assert j[2, 2] < v[14, 2] - 0.05 and v[152, 1] < j[2, 1] < v[13, 1] + 0.04  # hinge behind the mouth
    assert j[1, 1] < j[2, 1] and j[1, 2] < j[2, 2]  # neck below and behind the jaw hinge


def test_pure_jaw_rotation_moves_only_jaw_vertices_by_the_angle(demo: FaceModelData) -> None:
    angle = 0.25
    out = FaceModel(demo).forward(pose_jaw=np.array([[angle, 0.0, 0.0]]))
    rest = FaceModel(demo).forward()
    moved = np.linalg.norm(out.vertices[0] - rest.vertices[0], axis=1)
    w = demo.lbs_weights[:, 2]
    assert np.all(moved[w == 0] < 1e-12) and (w == 0).sum() > 250
    full = w == 1.0
    hinge = rest.joints[0, 2]
    rot = Rotation.from_rotvec([angle, 0, 0]).as_matrix()
    np.testing.assert_allclose(
        out.vertices[0, full], (demo.v_template[full] - hinge) @ rot.T + hinge, atol=1e-12
    )
    # a positive x rotation opens the mouth: the chin goes down, the upper lip stays
    assert out.vertices[0, 152, 1] < demo.v_template[152, 1] - 0.01 and moved[13] == 0.0
    # vertices with partial weight move less than fully weighted ones at the same radius
    r = np.linalg.norm((demo.v_template - hinge)[:, 1:], axis=1)  # distance from the hinge axis (x)
    part = (w > 0) & (w < 1)
    expected = 2 * r * np.sin(angle / 2) * w  # LBS blends endpoints: chord length scales with w
    np.testing.assert_allclose(moved[part], expected[part], rtol=1e-9)


def test_eye_rotation_moves_only_iris(demo: FaceModelData) -> None:
    out = FaceModel(demo).forward(pose_eye_left=np.array([[0.0, 0.3, 0.0]]))
    rest = FaceModel(demo).forward()
    moved = np.nonzero(np.linalg.norm(out.vertices[0] - rest.vertices[0], axis=1) > 1e-12)[0]
    assert set(moved.tolist()) <= set(range(473, 478)) and len(moved) >= 4


def test_bases_are_smooth_and_sized(demo: FaceModelData) -> None:
    mag = np.linalg.norm(demo.shapedirs, axis=1)  # (V, 300)
    n_mouth = 60
    np.testing.assert_allclose(mag[:, :n_mouth].max(0), 0.002, rtol=1e-5)  # mouth fields: peak 2 mm
    rms = np.sqrt((mag**2).mean(0))
    np.testing.assert_allclose(rms[n_mouth], 0.004, rtol=1e-5)
    # the mouth fields move the lips, not the forehead or the irises
    lips = [0, 13, 14, 17, 61, 291]
    assert (mag[lips, :n_mouth].max(0) > 10 * mag[[10, 151, *range(468, 478)], :n_mouth].max(0)).all()
    peak = np.linalg.norm(demo.exprdirs, axis=1).max(0)
    np.testing.assert_allclose(peak[:12], 0.006, rtol=1e-5)
    # the first expression component moves the lips apart: lower lip down, upper lip up
    assert demo.exprdirs[14, 1, 0] < 0 < demo.exprdirs[13, 1, 0]
    # orthogonal directions (scaled): Gram matrix of the unit-normalised bases is the identity
    for dirs in (demo.shapedirs, demo.exprdirs):
        q = dirs.reshape(-1, dirs.shape[-1])
        q = q / np.linalg.norm(q, axis=0)
        np.testing.assert_allclose(q.T @ q, np.eye(q.shape[1]), atol=1e-5)

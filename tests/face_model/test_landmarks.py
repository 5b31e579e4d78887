"""Barycentric landmark maths, embedding loaders (FLAME MediaPipe npz, DECA pickled npy), lip ids."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from hdtf3d.errors import AssetError
from hdtf3d.face_model.landmarks import (
    MP_INNER_LIP_LOWER,
    MP_INNER_LIP_UPPER,
    LandmarkEmbedding,
    deca68_landmarks,
    deca_yaw_bins,
    load_deca68_embedding,
    load_mediapipe_embedding,
    save_mediapipe_embedding,
    vertices_to_landmarks,
    vertices_to_landmarks_torch,
)

FACEMESH_CONNECTIONS = Path("/tmp/mpwheel/x/mediapipe/python/solutions/face_mesh_connections.py")


def _emb(rng: np.random.Generator, k: int, nf: int) -> LandmarkEmbedding:
    bary = rng.random((k, 3))
    return LandmarkEmbedding(rng.integers(0, nf, k), bary / bary.sum(1, keepdims=True), np.arange(k))


def test_barycentric_maths_by_hand() -> None:
    verts = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]]])
    faces = np.array([[0, 1, 2], [1, 2, 3]])
    emb = LandmarkEmbedding(
        np.array([0, 1]), np.array([[0.2, 0.3, 0.5], [1 / 3, 1 / 3, 1 / 3]]), np.array([7, 9])
    )
    out = vertices_to_landmarks(verts, faces, emb)
    np.testing.assert_allclose(out[0], [[0.3, 1.0, 0.0], [1 / 3, 2 / 3, 1.0]], atol=1e-15)
    tout = vertices_to_landmarks_torch(torch.from_numpy(verts), torch.from_numpy(faces), emb)
    np.testing.assert_allclose(tout.numpy(), out, atol=1e-15)


def test_landmarks_are_affine_invariant() -> None:
    """Barycentric points commute with affine maps of the mesh (sum of weights is 1)."""
    rng = np.random.default_rng(0)
    verts = rng.normal(size=(2, 30, 3))
    faces = rng.integers(0, 30, size=(40, 3))
    emb = _emb(rng, 25, 40)
    a, t = rng.normal(size=(3, 3)), rng.normal(size=3)
    np.testing.assert_allclose(
        vertices_to_landmarks(verts @ a.T + t, faces, emb),
        vertices_to_landmarks(verts, faces, emb) @ a.T + t,
        atol=1e-12,
    )


def test_mediapipe_embedding_roundtrip_and_errors(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    emb = _emb(rng, 105, 9976)
    path = tmp_path / "mediapipe_landmark_embedding.npz"
    save_mediapipe_embedding(emb, path)
    back = load_mediapipe_embedding(path)
    np.testing.assert_array_equal(back.face_idx, emb.face_idx)
    np.testing.assert_allclose(back.bary, emb.bary, atol=1e-7)  # stored as float32
    with pytest.raises(AssetError, match="missing keys"):
        np.savez(tmp_path / "bad.npz", lmk_face_idx=emb.face_idx)
        load_mediapipe_embedding(tmp_path / "bad.npz")
    with pytest.raises(AssetError, match="sum to 1"):
        np.savez(
            tmp_path / "bad.npz",
            lmk_face_idx=emb.face_idx,
            lmk_b_coords=emb.bary * 2,
            landmark_indices=emb.landmark_ids,
        )
        load_mediapipe_embedding(tmp_path / "bad.npz")
    with pytest.raises(AssetError, match="not found"):
        load_mediapipe_embedding(tmp_path / "absent.npz")


def _deca_dict(rng: np.random.Generator) -> dict[str, np.ndarray]:
    def bary(*shape: int) -> np.ndarray:
        b = rng.random((*shape, 3))
        return b / b.sum(-1, keepdims=True)

    return {
        "static_lmk_faces_idx": rng.integers(0, 40, 51),
        "static_lmk_bary_coords": bary(51),
        "dynamic_lmk_faces_idx": rng.integers(0, 40, (79, 17)),
        "dynamic_lmk_bary_coords": bary(79, 17),
        "full_lmk_faces_idx": rng.integers(0, 40, (1, 68)),
        "full_lmk_bary_coords": bary(1, 68),
    }


def test_deca68_embedding_and_dynamic_contour(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    raw = _deca_dict(rng)
    path = tmp_path / "landmark_embedding.npy"
    np.save(path, np.array(raw, dtype=object), allow_pickle=True)  # DECA's format: a pickled dict inside .npy
    emb = load_deca68_embedding(path)
    verts = rng.normal(size=(3, 30, 3))
    faces = rng.integers(0, 30, size=(40, 3))
    frontal = deca68_landmarks(verts, faces, emb)
    assert frontal.shape == (3, 68, 3)
    yaw = np.radians(np.array([0.0, 20.0, -50.0]))  # head rotation about +y (global only)
    bins = deca_yaw_bins(np.stack([np.zeros(3), yaw, np.zeros(3)], 1), np.zeros((3, 3)))
    np.testing.assert_array_equal(bins, [0, 39 + 20, 39])  # -yaw: 0 -> 0, -20 -> 59, +50 -> clip 39
    dyn = deca68_landmarks(verts, faces, emb, bins)
    b = 1
    tri = verts[b][faces[raw["dynamic_lmk_faces_idx"][bins[b]]]]
    np.testing.assert_allclose(
        dyn[b, :17], np.einsum("kcx,kc->kx", tri, raw["dynamic_lmk_bary_coords"][bins[b]])
    )
    np.testing.assert_allclose(dyn[:, 17:], vertices_to_landmarks(verts, faces, emb.static))


class _Evil:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


def test_deca_npy_with_forbidden_global_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "landmark_embedding.npy"
    marker = tmp_path / "pwned"
    np.save(path, np.array({"static_lmk_faces_idx": _Evil(marker)}, dtype=object), allow_pickle=True)
    with pytest.raises(AssetError, match="forbidden global") as err:
        load_deca68_embedding(path)
    assert str(path) in str(err.value)
    assert not marker.exists()


def test_inner_lip_ids_match_mediapipe_facemesh_lips() -> None:
    assert MP_INNER_LIP_UPPER[0] == MP_INNER_LIP_LOWER[0] == 78
    assert MP_INNER_LIP_UPPER[-1] == MP_INNER_LIP_LOWER[-1] == 308
    if not FACEMESH_CONNECTIONS.exists():
        pytest.skip("unpacked mediapipe wheel not present")
    ns: dict[str, object] = {}
    exec(compile(FACEMESH_CONNECTIONS.read_text(), str(FACEMESH_CONNECTIONS), "exec"), ns)  # noqa: S102
    lips = ns["FACEMESH_LIPS"]
    assert isinstance(lips, frozenset)
    for chain in (MP_INNER_LIP_UPPER, MP_INNER_LIP_LOWER):
        assert all((a, b) in lips for a, b in zip(chain[:-1], chain[1:], strict=True))

"""Tiny synthetic FLAME-layout models for the face-model tests."""

from __future__ import annotations

import numpy as np
import pytest

from hdtf3d.face_model.flame import NUM_EXPR_BASIS, NUM_SHAPE_BASIS, FaceModelData


def tiny_model(num_vertices: int = 9, seed: int = 0) -> FaceModelData:
    """Random but valid demo-flagged model with ``num_vertices`` vertices and a few triangles."""
    rng = np.random.default_rng(seed)
    v = num_vertices
    w = rng.random((v, 5))
    jr = rng.random((5, v))
    return FaceModelData(
        v_template=rng.normal(size=(v, 3)) * 0.05,
        faces=np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6], [6, 7, 8]]),
        shapedirs=rng.normal(size=(v, 3, NUM_SHAPE_BASIS)) * 1e-3,
        exprdirs=rng.normal(size=(v, 3, NUM_EXPR_BASIS)) * 1e-3,
        posedirs=rng.normal(size=(36, v * 3)) * 1e-3,
        j_regressor=jr / jr.sum(1, keepdims=True),
        parents=np.array([-1, 0, 1, 1, 1]),
        lbs_weights=w / w.sum(1, keepdims=True),
        name="tiny",
        is_demo=True,
    )


@pytest.fixture
def tiny() -> FaceModelData:
    return tiny_model()

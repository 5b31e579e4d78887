"""A face model loaded together with its MediaPipe landmark embedding (what the tracker and render use)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hdtf3d.face_model.flame import FaceModel, FaceModelData, load_face_model
from hdtf3d.face_model.landmarks import LandmarkEmbedding, load_mediapipe_embedding


@dataclass(frozen=True)
class FaceAssets:
    """A loaded face model and its MediaPipe landmark embedding."""

    data: FaceModelData
    embedding: LandmarkEmbedding

    def model(self, n_shape: int, n_expr: int) -> FaceModel:
        """The numpy model using the first n_shape / n_expr components."""
        return FaceModel(self.data, n_shape=n_shape, n_expr=n_expr)


def load_face_assets(face_model: Path, embedding: Path) -> FaceAssets:
    """Load a face model file and its MediaPipe landmark embedding."""
    return FaceAssets(load_face_model(face_model), load_mediapipe_embedding(embedding))

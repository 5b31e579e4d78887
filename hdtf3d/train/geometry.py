"""Face-model geometry for the losses and metrics: vertices, lip points and the schema's camera.

Two lip sets: the *inner* lip (MediaPipe's inner upper + inner lower contour, 20 points) scores LDE/LVE
as the paper's §4.2 says; *all* lip points (outer + inner contours of both lips, 40 points: "all 2D
landmarks of the upper and lower lip", eq. 10) feed the mouth-closure loss. A face model's embedding
may hold only some of them (FLAME's embeds 105 MediaPipe ids): only the embedded ones are used.

Camera convention (schemas/frame.v1.json, conventions.camera): ``X_cam = F @ R(cam_rotation) @ X +
cam_translation`` with F = diag(1, -1, -1); ``u = focal * X_cam.x / X_cam.z + cx`` (v likewise). FLAME's
global pose is applied as zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hdtf3d.errors import AssetError
from hdtf3d.face_model.flame import load_face_model
from hdtf3d.face_model.landmarks import (
    MP_INNER_LIP_LOWER,
    MP_INNER_LIP_UPPER,
    LandmarkEmbedding,
    load_mediapipe_embedding,
    vertices_to_landmarks_torch,
)
from hdtf3d.face_model.lbs import rodrigues
from hdtf3d.face_model.torch_model import FaceModelTorch

_FLIP = torch.tensor([1.0, -1.0, -1.0])


#: MediaPipe outer-lip contours (FACEMESH_LIPS outer loop), subject's right corner (61) to left (291)
MP_OUTER_LIP_UPPER: tuple[int, ...] = (61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291)
MP_OUTER_LIP_LOWER: tuple[int, ...] = (61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291)


def inner_lip_ids() -> np.ndarray:
    """(20,) MediaPipe ids of the inner upper lip followed by the inner lower lip (shared corners once)."""
    ids = list(dict.fromkeys([*MP_INNER_LIP_UPPER, *MP_INNER_LIP_LOWER]))
    return np.asarray(ids, dtype=np.int64)


def all_lip_ids() -> np.ndarray:
    """(40,) MediaPipe ids of every lip landmark: outer upper, outer lower, inner upper, inner lower."""
    ids = dict.fromkeys([*MP_OUTER_LIP_UPPER, *MP_OUTER_LIP_LOWER, *MP_INNER_LIP_UPPER, *MP_INNER_LIP_LOWER])
    return np.asarray(list(ids), dtype=np.int64)


def _rows_of(ids: np.ndarray, wanted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Embedding ids (L,), wanted MediaPipe ids (K,) -> (rows, ids) of the wanted ids the embedding holds."""
    row_of = {int(i): r for r, i in enumerate(ids)}
    present = [int(w) for w in wanted if int(w) in row_of]
    return (np.asarray([row_of[w] for w in present], dtype=np.int64), np.asarray(present, dtype=np.int64))


@dataclass
class FaceGeometry:
    """A torch face model with its MediaPipe landmark embedding.

    lip_rows: (K,) rows of the embedding's landmarks that are inner-lip ids (only the ids it embeds);
    lip_ids: (K,) the MediaPipe ids of those rows (the metrics' lip set);
    mouth_rows, mouth_ids: (M,) the same for every lip id (outer + inner, the mouth-closure set).
    """

    model: FaceModelTorch
    faces: torch.Tensor
    embedding: LandmarkEmbedding
    lip_rows: np.ndarray
    lip_ids: np.ndarray
    mouth_rows: np.ndarray
    mouth_ids: np.ndarray
    name: str

    def vertices(self, shape: torch.Tensor, expression: torch.Tensor, jaw: torch.Tensor, neck: torch.Tensor,
                 eye_left: torch.Tensor, eye_right: torch.Tensor) -> torch.Tensor:
        """shape (B, 100), expression (B, 50), jaw/neck/eye_left/eye_right (B, 3) -> vertices (B, V, 3)."""
        dtype = self.model.v_template.dtype
        out = self.model.forward(shape=shape.to(dtype), expression=expression.to(dtype),
                                 pose_global=torch.zeros_like(jaw, dtype=dtype), pose_neck=neck.to(dtype),
                                 pose_jaw=jaw.to(dtype), pose_eye_left=eye_left.to(dtype),
                                 pose_eye_right=eye_right.to(dtype))
        return out.vertices.to(torch.float32)

    def window_vertices(self, identity: dict[str, torch.Tensor], expression: torch.Tensor,
                        jaw: torch.Tensor) -> torch.Tensor:
        """Meshes of windows: identity ``shape`` (B, 100), ``pose_neck``/``pose_eye_left``/``pose_eye_right``
        (B, 3) shared by the window's frames; expression (B, T, 50), jaw (B, T, 3) -> (B*T, V, 3)."""
        b, t = jaw.shape[:2]

        def per_frame(name: str) -> torch.Tensor:
            return identity[name].repeat_interleave(t, 0)

        return self.vertices(per_frame("shape"), expression.reshape(b * t, -1), jaw.reshape(b * t, -1),
                             per_frame("pose_neck"), per_frame("pose_eye_left"), per_frame("pose_eye_right"))

    def landmarks(self, vertices: torch.Tensor) -> torch.Tensor:
        """vertices (B, V, 3) -> the embedding's landmarks (B, L, 3) (rows ordered as the embedding's ids)."""
        return vertices_to_landmarks_torch(vertices, self.faces, self.embedding).to(torch.float32)

    def lips(self, vertices: torch.Tensor) -> torch.Tensor:
        """vertices (B, V, 3) -> inner-lip points (B, K, 3)."""
        return self.landmarks(vertices)[:, torch.as_tensor(self.lip_rows)]

    def opening_pairs(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(P, 2) columns of a point set with MediaPipe ``ids`` (default: :meth:`lips`' ``lip_ids``)
        pairing inner-upper with inner-lower lip points (corners left out)."""
        col = {int(i): c for c, i in enumerate(self.lip_ids if ids is None else ids)}
        pairs = [(col[u], col[lo]) for u, lo in zip(MP_INNER_LIP_UPPER[1:-1], MP_INNER_LIP_LOWER[1:-1],
                                                    strict=True) if u in col and lo in col]
        return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)

    def mouth(self, vertices: torch.Tensor) -> torch.Tensor:
        """vertices (B, V, 3) -> every embedded lip point, outer + inner contours (B, M, 3)."""
        return self.landmarks(vertices)[:, torch.as_tensor(self.mouth_rows)]


def load_geometry(face_model_path: Path, embedding_path: Path) -> FaceGeometry:
    """Load a face model (.pkl/.npz) and its MediaPipe embedding; fails if it embeds no inner-lip id."""
    data = load_face_model(face_model_path)
    emb = load_mediapipe_embedding(embedding_path)
    ids = np.asarray(emb.landmark_ids, dtype=np.int64)
    rows, present = _rows_of(ids, inner_lip_ids())
    if not len(present):
        raise AssetError(embedding_path, "the landmark embedding holds none of the MediaPipe inner-lip ids")
    mouth_rows, mouth_ids = _rows_of(ids, all_lip_ids())
    model = FaceModelTorch(data, n_shape=100, n_expr=50)
    model.eval()
    faces = torch.as_tensor(np.asarray(data.faces, dtype=np.int64))
    return FaceGeometry(model=model, faces=faces, embedding=emb, lip_rows=rows, lip_ids=present,
                        mouth_rows=mouth_rows, mouth_ids=mouth_ids, name=data.name)


def project(points: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor, focal: torch.Tensor,
            principal_point: torch.Tensor) -> torch.Tensor:
    """Model-space points (B, K, 3) -> pixels (B, K, 2) with the schema camera.

    rotation, translation: (B, 3); focal: (B,); principal_point: (B, 2).
    """
    x_cam = points @ rodrigues(rotation).transpose(1, 2)
    x_cam = x_cam * _FLIP.to(points) + translation[:, None, :]
    uv = x_cam[..., :2] / x_cam[..., 2:3]
    return uv * focal[:, None, None] + principal_point[:, None, :]

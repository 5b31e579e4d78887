"""Synthetic talking-head sequences with a known camera for the fitting recovery tests."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from hdtf3d.fitting.clip_measurements import ClipMeasurements
from hdtf3d.fitting.projection import project_points
from hdtf3d.types import FlameCodes

DEMO_MODEL = Path(__file__).resolve().parents[2] / "hdtf3d/assets/demo/face_model/demo_face_model.npz"
WIDTH, HEIGHT, FOCAL = 1280, 720, 1000.0


@dataclass(frozen=True)
class Sequence:
    """model (N, 478, 3), clean projections uv (N, 478, 2), rotation (N, 3), translation (N, 3), t (N,),
    and the true camera (focal px, principal point (2,), image size)."""

    model: np.ndarray
    uv: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    t: np.ndarray
    focal: float = FOCAL
    pp: tuple[float, float] = (WIDTH / 2, HEIGHT / 2)
    size: tuple[int, int] = (WIDTH, HEIGHT)

    def subset(self, keep: np.ndarray | slice) -> Sequence:
        return Sequence(self.model[keep], self.uv[keep], self.rotation[keep], self.translation[keep],
                        self.t[keep])


def _face_points(n: int, rng: np.random.Generator) -> np.ndarray:
    """Landmarks (N, 478, 3) of the demo face model with a fixed shape and an expression trajectory."""
    if DEMO_MODEL.exists():
        from hdtf3d.face_model.flame import FaceModel, load_face_model

        model = FaceModel(load_face_model(DEMO_MODEL), n_shape=100, n_expr=50)
        shape = np.repeat(rng.normal(scale=0.5, size=(1, 100)), n, axis=0)
        phase = np.linspace(0, 4 * np.pi, n)[:, None]
        expression = np.sin(phase + rng.uniform(0, 2 * np.pi, size=(1, 50))) * 0.8
        jaw = np.zeros((n, 3))
        jaw[:, 0] = 0.15 * (1 + np.sin(3 * phase[:, 0]))
        return model.forward(shape=shape, expression=expression, pose_jaw=jaw).vertices
    # face-like fallback: an ellipsoidal cap ~15 cm wide, 20 cm tall, 8 cm deep
    u = rng.uniform(-1, 1, size=(478, 2))
    u /= np.maximum(1.0, np.linalg.norm(u, axis=1, keepdims=True))
    z = 0.08 * np.sqrt(np.clip(1 - np.sum(u**2, axis=1), 0, 1))
    pts = np.column_stack([0.075 * u[:, 0], 0.1 * u[:, 1], z])
    return np.repeat(pts[None], n, axis=0)


def make_sequence(n: int = 120, seed: int = 0) -> Sequence:
    """A head turning +-25 deg (yaw) and nodding +-15 deg (pitch), 0.5..1 m away, 25 fps."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 25.0
    s = np.linspace(0, 2 * np.pi, n)
    yaw = np.radians(25) * np.sin(s)
    pitch = np.radians(15) * np.sin(2 * s + 0.5)
    roll = np.radians(5) * np.sin(3 * s)
    from scipy.spatial.transform import Rotation

    rotation = Rotation.from_euler("yxz", np.column_stack([yaw, pitch, roll])).as_rotvec()
    depth = 0.75 + 0.25 * np.sin(1.5 * s)
    translation = np.column_stack([0.08 * np.sin(s + 1.0) * depth, 0.05 * np.cos(2 * s) * depth, depth])
    model = _face_points(n, rng)
    uv = project_points(model, rotation, translation, FOCAL, np.array([WIDTH / 2, HEIGHT / 2]))
    return Sequence(model, uv, rotation, translation, t)


@pytest.fixture(scope="module")
def sequence() -> Sequence:
    return make_sequence()


@pytest.fixture(scope="module")
def sequence_factory() -> Callable[..., Sequence]:
    """``make_sequence(n=120, seed=0)`` for tests that need their own sequence."""
    return make_sequence


def measurements_of(t: np.ndarray, found: np.ndarray, landmarks: np.ndarray, affine: np.ndarray,
                    lo: np.ndarray, hi: np.ndarray) -> ClipMeasurements:  # fmt: skip
    """Whole-clip measurements of a synthetic clip: ``landmarks`` (N, K, 2) px with their box corners
    ``lo``/``hi`` (N, 2), crop ``affine`` (N, 2, 3); encoder codes zero but a weak-perspective camera."""
    n = t.shape[0]
    zeros = lambda k: np.zeros((n, k), np.float32)  # noqa: E731
    codes = FlameCodes(
        shape=zeros(100), expression=zeros(50), expression_coarse=zeros(50), pose_global=zeros(3),
        pose_jaw=zeros(3), albedo=zeros(50), light_sh=zeros(27),
        cam_weak=np.tile(np.float32([9.0, 0.0, 0.0]), (n, 1)),
    )  # fmt: skip
    return ClipMeasurements(
        timestamp_s=t, face_found=found, num_faces=np.ones(n, np.int16),
        det_box_xyxy=np.column_stack([lo, hi]).astype(np.float32), det_score=np.full(n, 0.9, np.float32),
        landmarks_px=landmarks.astype(np.float32), landmark_confidence=np.full(n, 0.95, np.float32),
        presence_logit=np.full(n, 20.0, np.float32), implausible_reason=np.full(n, "", object),
        crop_affine=affine, codes=codes,
    )  # fmt: skip

"""MediaPipe face mesh (468 points + face-presence) on a rotation-aligned ROI, and its ROIs.

face_landmark.tflite: input 1x192x192x3 RGB in [0, 1]; outputs 468x(x, y, z) in tensor pixels and
one face-presence logit (mediapipe/modules/face_landmark/face_landmark_cpu.pbtxt).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdtf3d.perception.roi import (
    RotatedRect,
    affine_scale,
    apply_affine,
    invert_affine,
    rect_from_points,
    rect_to_affine,
    warp,
)
from hdtf3d.perception.runtime import TfliteModel

NUM_MESH = 468
#: mesh points giving the ROI rotation when tracking (MediaPipe: outer eye corners 33 -> 263)
ROI_ROTATION_POINTS = (33, 263)


@dataclass(frozen=True)
class MeshResult:
    """Face mesh on one frame.

    points: (468, 2) frame pixels.  z: (468,) relative depth in frame pixels (smaller = nearer).
    presence: face-presence probability in [0, 1].  roi: the rect the mesh was run on.
    logit: the presence logit (clipped to +-100; it still orders results whose presence rounds to 1).
    """

    points: np.ndarray
    z: np.ndarray
    presence: float
    roi: RotatedRect
    logit: float = float("nan")


def roi_from_detection(keypoints: np.ndarray, box: np.ndarray, scale: float) -> RotatedRect:
    """Mesh ROI from a detection (MediaPipe FaceDetectionFrontDetectionToRoi).

    keypoints: (6, 2) frame pixels (rotation from keypoint 0 to 1).  box: (4,) xyxy.
    """
    corners = box.reshape(2, 2)
    return rect_from_points(corners, keypoints[0], keypoints[1], scale)


def roi_from_landmarks(points: np.ndarray, scale: float) -> RotatedRect:
    """Mesh ROI for the next frame from this frame's mesh points ``(>=468, 2)`` (MediaPipe tracking)."""
    mesh = points[:NUM_MESH]
    return rect_from_points(mesh, mesh[ROI_ROTATION_POINTS[0]], mesh[ROI_ROTATION_POINTS[1]], scale)


class FaceMesh:
    """``run(image, roi)`` → ``MeshResult``."""

    def __init__(self, model: TfliteModel) -> None:
        self.model = model
        self.size = model.input_hw[0]

    def run(self, image: np.ndarray, roi: RotatedRect) -> MeshResult:
        """Mesh of the face in ``roi`` of ``image (H, W, 3)`` uint8 RGB."""
        affine = rect_to_affine(roi, self.size, self.size)
        tensor = warp(image, affine, self.size, self.size, half_pixel=False).astype(np.float32)[None] / 255.0
        outs = self.model.run(tensor)
        raw = self.model.output_by_size(outs, NUM_MESH * 3).reshape(NUM_MESH, 3).astype(np.float64)
        logit = float(np.clip(self.model.output_by_size(outs, 1)[0], -100.0, 100.0))
        points = apply_affine(raw[:, :2], invert_affine(affine))
        z = raw[:, 2] / affine_scale(affine)
        return MeshResult(points, z, 1.0 / (1.0 + np.exp(-logit)), roi, logit)

"""MediaPipe iris landmarks: 5 points per eye from 64x64 eye crops, assembled into 478 points.

mediapipe/modules/iris_landmark/iris_landmark_cpu.pbtxt: the eye ROI is the square around two
eye-corner mesh points scaled by 2.3 and rotated along them; the input is RGB in [0, 1]; the eye
whose corners are 362/263 is mirrored so both look like the 33/133 eye to the model.  Output
``output_iris``: 5 x (x, y, z), centre first, in tensor pixels.  MediaPipe's 478-point order
(iris_tracking_cpu.pbtxt → IrisRendererCpu): 468-472 the iris of the 33/133 eye (the subject's
right eye, on the image left), 473-477 the iris of the 362/263 eye; within each eye: centre, then
the contour points towards image +x, -y (up), -x, +y (the order of MediaPipe's 478-point attention
mesh, so the mirrored eye's contour points 1 and 3 are swapped back after un-mirroring).
"""

from __future__ import annotations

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

NUM_LANDMARKS = 478
#: (corner a, corner b, mirrored) for the eyes in 478-point order
EYES = ((33, 133, False), (362, 263, True))
IRIS_START = (468, 473)
#: iris output order of a mirrored eye crop → image-oriented order
MIRRORED_ORDER = np.array([0, 3, 2, 1, 4])


def eye_roi(points: np.ndarray, a: int, b: int, scale: float) -> RotatedRect:
    """Eye ROI from mesh points ``(>=468, 2)`` ``a`` and ``b`` (MediaPipe IrisLandmarkLandmarksToRoi)."""
    corners = points[[a, b]]
    return rect_from_points(corners, corners[0], corners[1], scale)


class IrisModel:
    """``run(image, mesh_points)`` → iris points ``(2, 5, 2)`` and depths ``(2, 5)``, frame pixels."""

    def __init__(self, model: TfliteModel, roi_scale: float = 2.3) -> None:
        self.model = model
        self.size = model.input_hw[0]
        self.roi_scale = roi_scale

    def run(self, image: np.ndarray, mesh_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both irises for ``image (H, W, 3)`` uint8 RGB given ``mesh_points (468, 2)`` frame pixels."""
        pts = np.zeros((2, 5, 2))
        zs = np.zeros((2, 5))
        for e, (a, b, mirrored) in enumerate(EYES):
            affine = rect_to_affine(eye_roi(mesh_points, a, b, self.roi_scale), self.size, self.size,
                                    flip=mirrored)
            crop = warp(image, affine, self.size, self.size, half_pixel=False)
            tensor = crop.astype(np.float32)[None] / 255.0
            raw = self.model.output_by_size(self.model.run(tensor), 15).reshape(5, 3).astype(np.float64)
            if mirrored:
                raw = raw[MIRRORED_ORDER]
            pts[e] = apply_affine(raw[:, :2], invert_affine(affine))
            zs[e] = raw[:, 2] / affine_scale(affine)
        return pts, zs


def assemble_478(mesh_points: np.ndarray, mesh_z: np.ndarray, iris_points: np.ndarray,
                 iris_z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """468 mesh + 2x5 iris → ``(478, 2)`` points and ``(478,)`` depths in MediaPipe's order.

    Iris depth is relative to its own eye crop; it is re-anchored to the mesh depth of the two eye
    corners so all 478 depths share one reference.
    """
    points = np.concatenate([mesh_points, iris_points.reshape(10, 2)], axis=0)
    z = np.empty(NUM_LANDMARKS)
    z[:468] = mesh_z
    for e, (a, b, _) in enumerate(EYES):
        z[IRIS_START[e]:IRIS_START[e] + 5] = iris_z[e] - iris_z[e, 0] + 0.5 * (mesh_z[a] + mesh_z[b])
    return points, z

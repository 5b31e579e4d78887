"""Is this mesh a human face?  Geometric checks on the 478 landmarks.

The detector and the mesh's face-presence flag both accept animal faces (a dog photo: detector
0.78, presence 1.0).  The mesh model always regresses a face-like topology, but on a non-human face
its proportions break: the eye line, nose and mouth no longer sit at human distances, one eye
collapses, or the iris model (run on its own eye crops) puts the iris outside the eye opening.
All distances are measured in the face's own frame (x along the eye axis, y perpendicular, down
the face) in units of the inter-ocular distance, so the check is invariant to in-plane rotation and
scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdtf3d.perception.config import PlausibilityConfig

#: MediaPipe mesh ids used by the check
EYE_A = (33, 133)  # corners of the eye on the image left (subject's right)
EYE_B = (362, 263)  # corners of the eye on the image right
CHEEKS = (234, 454)
NOSE_TIP = 1
MOUTH = (13, 14)  # inner-lip centres, upper and lower
#: closed eye-opening contours (MediaPipe FACEMESH_LEFT_EYE / RIGHT_EYE rings)
EYE_RING_A = (33, 246, 161, 160, 159, 158, 157, 173, 133, 155, 154, 153, 145, 144, 163, 7)
EYE_RING_B = (362, 398, 384, 385, 386, 387, 388, 466, 263, 249, 390, 373, 374, 380, 381, 382)
IRIS_CENTRES = (468, 473)


@dataclass(frozen=True)
class PlausibilityReport:
    """Measured ratios and the verdict (``reason`` names the first failed check, '' if ok)."""

    ok: bool
    reason: str
    face_width: float
    nose_drop: float
    mouth_drop: float
    mouth_offset: float
    eye_asymmetry: float
    iris_inside: int


def _point_in_polygon(p: np.ndarray, poly: np.ndarray) -> bool:
    """Even-odd rule: is ``p (2,)`` inside the closed polygon ``poly (K, 2)``?"""
    x, y = p
    inside = False
    for (x0, y0), (x1, y1) in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def check_face(points: np.ndarray, config: PlausibilityConfig) -> PlausibilityReport:
    """Check ``points (478, 2)`` frame pixels (iris points may be NaN: that check is then skipped)."""
    eye_a = points[list(EYE_A)].mean(0)
    eye_b = points[list(EYE_B)].mean(0)
    axis = eye_b - eye_a
    iod = float(np.linalg.norm(axis))
    if not np.isfinite(iod) or iod < 1e-6:
        nan = float("nan")
        return PlausibilityReport(False, "eyes coincide", nan, nan, nan, nan, nan, 0)
    ux = axis / iod
    uy = np.array([-ux[1], ux[0]])  # image y is down, so this points down the face
    mid = 0.5 * (eye_a + eye_b)

    def local(p: np.ndarray) -> np.ndarray:
        d = p - mid
        return np.array([d @ ux, d @ uy]) / iod

    face_width = float(np.linalg.norm(points[CHEEKS[1]] - points[CHEEKS[0]]) / iod)
    nose = local(points[NOSE_TIP])
    mouth = local(points[list(MOUTH)].mean(0))
    width_a = float(np.linalg.norm(points[EYE_A[1]] - points[EYE_A[0]]))
    width_b = float(np.linalg.norm(points[EYE_B[1]] - points[EYE_B[0]]))
    asym = float(max(width_a, width_b) / max(min(width_a, width_b), 1e-6))
    iris_inside = 0
    iris_checked = np.isfinite(points[list(IRIS_CENTRES)]).all()
    if iris_checked:
        for centre, ring in zip(IRIS_CENTRES, (EYE_RING_A, EYE_RING_B), strict=True):
            iris_inside += int(_point_in_polygon(points[centre], points[list(ring)]))

    c = config
    checks = (
        (c.face_width_range[0] <= face_width <= c.face_width_range[1], "face width / eye distance"),
        (c.nose_drop_range[0] <= nose[1] <= c.nose_drop_range[1], "nose below the eyes"),
        (c.mouth_drop_range[0] <= mouth[1] <= c.mouth_drop_range[1], "mouth below the eyes"),
        (mouth[1] > nose[1], "mouth below the nose"),
        (abs(mouth[0]) <= c.max_mouth_offset, "mouth centred under the eyes"),
        (asym <= c.max_eye_asymmetry, "eye widths"),
        (not iris_checked or iris_inside >= c.min_iris_inside, "iris inside the eye opening"),
    )
    reason = next((name for passed, name in checks if not passed), "")
    return PlausibilityReport(
        reason == "", reason, face_width, float(nose[1]), float(mouth[1]), float(mouth[0]), asym, iris_inside
    )

"""Is this mesh a human face?  The mesh's face-presence logit, then geometric checks on the 478 landmarks.

**Face-presence logit.**  MediaPipe's mesh model has a face-presence head; the tracker's
``min_presence`` (0.5, MediaPipe's) is on its sigmoid, which saturates: a frontal Shiba photo scores
0.99989 (logit 9.1), a human 1.0.  The logit does not saturate.  On the corpus's human frames it has
a median of 25, a 1 % quantile of 15.6 and a minimum of 4.0 (a grimace, eyes shut); on the 11
animal photos the detector finds (dogs, cats, a capuchin) it is 0.1 to 14.0.  Confidence needs
``confident_presence_logit`` (16, about the corpus's 1 % quantile): a face below it is kept but
doubtful (``low_confidence``, reason :data:`REASON_DOUBTFUL`), and one below ``min_presence_logit``
(2, under every corpus frame) is rejected (face lost, reason :data:`REASON_PRESENCE`).  Both were
set from the corpus alone and checked on held-out clips and photos (docs/in-the-wild.md).

**Geometry.**  The mesh model always regresses a face-like topology, and on most non-human faces
its proportions stay human (it projects onto what it knows), so these checks catch gross failures
only: the eye line, nose and mouth not at human distances, one eye collapsed, or the iris model (run
on its own eye crops) putting the iris outside the eye opening.  All distances are measured in the
face's own frame (x along the eye axis, y perpendicular, down the face) in units of the inter-ocular
distance, so the check is invariant to in-plane rotation and scale.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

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
#: reason of a face rejected for its face-presence logit
REASON_PRESENCE = "face-presence logit"
#: reason of a face kept as doubtful (low_confidence): logit between the two thresholds
REASON_DOUBTFUL = "low face-presence logit"
#: every reason a face can be rejected or doubted for, in the order the checks run
REASONS = (
    REASON_PRESENCE, "eyes coincide", "face width / eye distance", "nose below the eyes",
    "mouth below the eyes", "mouth below the nose", "mouth centred under the eyes", "eye widths",
    "iris inside the eye opening", REASON_DOUBTFUL,
)  # fmt: skip


@dataclass(frozen=True)
class PlausibilityReport:
    """Measured ratios and the verdict.

    ``reason`` names the first failed check ('' if ok); ``doubt`` is :data:`REASON_DOUBTFUL` when an
    accepted face's logit is below ``confident_presence_logit`` ('' otherwise).
    """

    ok: bool
    reason: str
    face_width: float
    nose_drop: float
    mouth_drop: float
    mouth_offset: float
    eye_asymmetry: float
    iris_inside: int
    presence_logit: float = float("nan")
    doubt: str = ""


def _point_in_polygon(p: np.ndarray, poly: np.ndarray) -> bool:
    """Even-odd rule: is ``p (2,)`` inside the closed polygon ``poly (K, 2)``?"""
    x, y = p
    inside = False
    for (x0, y0), (x1, y1) in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def check_face(
    points: np.ndarray, config: PlausibilityConfig, presence_logit: float = float("nan")
) -> PlausibilityReport:
    """Check ``points (478, 2)`` frame pixels (iris points may be NaN: that check is then skipped) and
    the mesh's face-presence logit (NaN: not checked)."""
    report = _check_geometry(points, config)
    logit = float(presence_logit)
    if np.isfinite(logit) and logit < config.min_presence_logit:
        return replace(report, ok=False, reason=REASON_PRESENCE, presence_logit=logit)
    doubt = REASON_DOUBTFUL if report.ok and logit < config.confident_presence_logit else ""
    return replace(report, presence_logit=logit, doubt=doubt)


def _check_geometry(points: np.ndarray, config: PlausibilityConfig) -> PlausibilityReport:
    """The geometric checks of ``check_face``."""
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


def rejection_note(face_found: np.ndarray, reasons: np.ndarray) -> str:
    """'' or '; K frames rejected as not a plausible human face (reason: n, ...)' for an error message
    (face_found (N,) bool, reasons (N,) str: ``FaceTrack.implausible_reason``)."""
    rejected = reasons[~face_found & (reasons != "")].astype(str)
    if rejected.size == 0:
        return ""
    names, counts = np.unique(rejected, return_counts=True)
    detail = ", ".join(f"{n}: {c}" for n, c in zip(names, counts, strict=True))
    return f"; {rejected.size} frame(s) rejected as not a plausible human face ({detail})"

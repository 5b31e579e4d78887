"""Typed configs of the perception stage (detector, mesh/iris tracking, plausibility, encoder crops).

Defaults reproduce MediaPipe's face_detection / face_landmark / iris_landmark graphs unless noted.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class DetectorConfig:
    """BlazeFace post-processing (TensorsToDetections + weighted NMS)."""

    min_score_full: float = 0.6  #: score threshold of the full-range model (MediaPipe: 0.6)
    min_score_short: float = 0.5  #: score threshold of the short-range model (MediaPipe: 0.5)
    nms_iou: float = 0.3  #: weighted-NMS overlap threshold (MediaPipe: 0.3)
    score_clip: float = 100.0  #: logits are clipped to +-this before the sigmoid
    short_range_fallback: bool = True  #: run short-range when full-range finds nothing
    upside_down: bool = True  #: also start from the frame turned 180 deg; the higher mesh presence wins


@dataclass(frozen=True)
class PlausibilityConfig:
    """Checks that reject non-human 'faces' (see plausibility.py): the mesh's face-presence logit,
    then the geometry of the 478 landmarks.

    Distances are in units of the inter-ocular distance (between the two eye centres), in the
    face's own frame (x along the eye axis, y down the face).  The two logit thresholds were set
    from the corpus's human frames alone (docs/in-the-wild.md); both are part of the hashed config.
    """

    enabled: bool = True  #: run the check at all
    min_presence_logit: float = 2.0  #: mesh face-presence logit below this: not a human face (lost)
    confident_presence_logit: float = 16.0  #: below this (and >= the minimum): kept, low_confidence
    face_width_range: tuple[float, float] = (1.3, 3.6)  #: cheek-to-cheek width / eye distance
    nose_drop_range: tuple[float, float] = (0.25, 1.4)  #: nose-tip drop below the eye line
    mouth_drop_range: tuple[float, float] = (0.6, 2.0)  #: mouth-centre drop below the eye line
    max_mouth_offset: float = 0.8  #: |x| of the mouth centre from the eye midpoint
    max_eye_asymmetry: float = 2.5  #: ratio of the two eye widths (yaw shrinks one of them)
    min_iris_inside: int = 1  #: eyes (0-2) whose iris centre must lie inside the mesh eye contour


@dataclass(frozen=True)
class PerceptionConfig:
    """The MediaPipe-style tracking loop: detect, then crop each frame from the last landmarks."""

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    roi_scale_detection: float = 1.5  #: mesh ROI side / detection box side (MediaPipe: 1.5)
    roi_scale_landmarks: float = 1.5  #: mesh ROI side / landmark box side (MediaPipe: 1.5)
    iris_roi_scale: float = 2.3  #: eye ROI side / eye-corner box side (MediaPipe: 2.3)
    min_presence: float = 0.5  #: face-presence score below which tracking is lost (MediaPipe: 0.5)
    min_box_px: float = 12.0  #: landmark box smaller than this (pixels) counts as collapsed
    detect_every: int = 0  #: also run the detector every N tracked frames to count faces (0: never)
    min_match_iou: float = 0.1  #: IoU with the last box that keeps a re-detected face the same person
    centre_weight: float = 0.5  #: start-of-clip choice: area * (1 - centre_weight * centre distance)
    with_iris: bool = True  #: run the iris model (else points 468-477 are NaN)


@dataclass(frozen=True)
class CropConfig:
    """DECA/EMOCA-style square crop around the landmarks for the encoders.

    DECA's ``bbox2point(type='kpt68')`` on the box of 68 FAN/iBUG landmarks (as EMOCA's video
    pipeline): side = mean(box w, box h) * 1.1, centred on the landmark box, then scaled by 1.25.
    """

    size: int = 224  #: output side, pixels
    scale: float = 1.25  #: DECA/EMOCA crop scale
    box_factor: float = 1.1  #: DECA's landmark-box enlargement before ``scale``
    box_side: str = "mean"  #: "mean" (DECA/EMOCA) or "max" of the landmark box width and height
    centre_shift_y: float = 0.0  #: centre shift down, as a fraction of the side (DECA kpt68: 0)
    box_points: str = "ibug68"  #: box from "ibug68" (EMOCA's 68 points, via MediaPipe) or "all" points

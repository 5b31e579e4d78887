"""The MediaPipe-style face tracking loop over the frames of one clip (one identity per clip).

Per frame: if a face was tracked in the previous frame, crop this frame from the previous
landmarks (MediaPipe's FaceLandmarkLandmarksToRoi); otherwise — or when the face-presence score
drops below ``min_presence``, the landmark box collapses or the plausibility check fails — run the
detector (full-range, short-range as fallback) and start from the detection ROI.  Among several
detections the primary face is the largest/most central one at the start of the clip and, after
that, the one overlapping the last tracked box (continuity), so a clip keeps one identity.
Every frame says why a face was rejected as not human or kept as doubtful
(``FaceTrack.implausible_reason``, :mod:`hdtf3d.perception.plausibility`).

Upside-down faces: BlazeFace gives the roll of a face turned by up to ~90 deg, but on a face turned
180 deg it returns upright eye keypoints, so the mesh would be laid upright over it (and accepted).
With ``detector.upside_down`` every detection step also detects on the frame turned 180 deg; both
starts are meshed and the one with the higher face-presence logit wins (the mesh run the right way
up scores higher in every case we measured: 128 px to 720p, upright and turned).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from hdtf3d.perception.config import PerceptionConfig
from hdtf3d.perception.detector import Detections, FaceDetector, box_iou
from hdtf3d.perception.face_mesh import FaceMesh, MeshResult, roi_from_detection, roi_from_landmarks
from hdtf3d.perception.iris import NUM_LANDMARKS, IrisModel, assemble_478
from hdtf3d.perception.plausibility import check_face
from hdtf3d.perception.runtime import TfliteModel
from hdtf3d.types import FaceTrack, FrameBatch

#: the bundled MediaPipe models (the asset registry may resolve others)
BUNDLED_DIR = Path(__file__).resolve().parents[1] / "assets" / "demo" / "mediapipe"
BUNDLED_FILES = {
    "face_detector_full": "face_detection_full_range_sparse.tflite",
    "face_detector_short": "face_detection_short_range.tflite",
    "face_mesh": "face_landmark.tflite",
    "iris": "iris_landmark.tflite",
}


class _AssetPaths(Protocol):
    def path(self, asset_id: str) -> Path: ...


@dataclass(frozen=True)
class PerceptionModels:
    """The four loaded tflite models."""

    detector_full: TfliteModel
    detector_short: TfliteModel
    face_mesh: TfliteModel
    iris: TfliteModel

    @staticmethod
    def from_paths(paths: dict[str, Path], num_threads: int | None = None) -> PerceptionModels:
        """Load from ``{asset id: file}`` (ids: face_detector_full, face_detector_short, face_mesh, iris)."""
        return PerceptionModels(*(TfliteModel(paths[k], num_threads) for k in BUNDLED_FILES))

    @staticmethod
    def from_assets(assets: _AssetPaths, num_threads: int | None = None) -> PerceptionModels:
        """Load through an ``AssetSet`` (anything with ``.path(asset_id)``)."""
        return PerceptionModels.from_paths({k: assets.path(k) for k in BUNDLED_FILES}, num_threads)

    @staticmethod
    def bundled(num_threads: int | None = None) -> PerceptionModels:
        """The MediaPipe models shipped in ``hdtf3d/assets/demo/mediapipe``."""
        paths = {k: BUNDLED_DIR / f for k, f in BUNDLED_FILES.items()}
        return PerceptionModels.from_paths(paths, num_threads)


@dataclass(frozen=True)
class _Face:
    points: np.ndarray  # (478, 2)
    z: np.ndarray  # (478,)
    presence: float
    box: np.ndarray  # (4,) xyxy of the 468 mesh points
    logit: float  # face-presence logit of the mesh
    doubt: str = ""  # why the face is kept but doubtful ('' if not: hdtf3d.perception.plausibility)


class FaceTracker:
    """``run(frames) -> FaceTrack``; stateful across the batches of one clip (``reset()`` between clips)."""

    def __init__(self, models: PerceptionModels, config: PerceptionConfig | None = None) -> None:
        self.config = config or PerceptionConfig()
        self.full = FaceDetector(models.detector_full, True, self.config.detector)
        self.short = FaceDetector(models.detector_short, False, self.config.detector)
        self.mesh = FaceMesh(models.face_mesh)
        self.iris = IrisModel(models.iris, self.config.iris_roi_scale)
        self.reset()

    def reset(self) -> None:
        """Forget the tracked face (start of a new clip)."""
        self._prev: np.ndarray | None = None  # last frame's 478 points while tracking
        self._last_box: np.ndarray | None = None  # last tracked box, kept after a loss
        self._det_score = float("nan")  # score of the detection that started the track
        self._since_detect = 0
        self._rejected = ""  # why this frame's first implausible mesh was rejected ('' if none)

    def detect(self, image: np.ndarray) -> Detections:
        """All faces in ``image (H, W, 3)`` uint8: full-range, then short-range if it found none."""
        dets = self.full.detect(image)
        if len(dets) == 0 and self.config.detector.short_range_fallback:
            dets = self.short.detect(image)
        return dets

    def run(self, frames: FrameBatch) -> FaceTrack:
        """Track the primary face through ``frames`` (continuing from the previous batch)."""
        b = len(frames)
        found = np.zeros(b, bool)
        boxes = np.full((b, 4), np.nan, np.float32)
        scores = np.full(b, np.nan, np.float32)
        num_faces = np.full(b, -1, np.int16)
        points = np.full((b, NUM_LANDMARKS, 2), np.nan, np.float32)
        depth = np.full((b, NUM_LANDMARKS), np.nan, np.float32)
        conf = np.full(b, np.nan, np.float32)
        logits = np.full(b, np.nan, np.float32)
        reasons = np.full(b, "", object)
        for i in range(b):
            face, num_faces[i] = self._frame(frames.images[i])
            if face is not None:
                found[i] = True
                boxes[i], scores[i], points[i], depth[i], conf[i], logits[i] = (
                    face.box, self._det_score, face.points, face.z, face.presence, face.logit)
            reasons[i] = face.doubt if face is not None else self._rejected
        return FaceTrack(found, boxes, scores, num_faces, points, depth, conf, logits, reasons)

    def _frame(self, image: np.ndarray) -> tuple[_Face | None, int]:
        cfg = self.config
        face: _Face | None = None
        num_faces = -1
        self._rejected = ""
        if self._prev is not None:
            self._since_detect += 1
            if cfg.detect_every > 0 and self._since_detect >= cfg.detect_every:
                num_faces, self._since_detect = len(self.detect(image)), 0
            roi = roi_from_landmarks(self._prev, cfg.roi_scale_landmarks)
            face = self._accept(image, self.mesh.run(image, roi))
        if face is None:
            dets = self.detect(image)
            num_faces, self._since_detect = len(dets), 0
            face = self._start(image, dets)
            if cfg.detector.upside_down:
                h, w = image.shape[:2]
                turned = self.detect(np.ascontiguousarray(image[::-1, ::-1])).turned_180(w, h)
                score = self._det_score
                other = self._start(image, turned)
                if other is not None and (face is None or other.logit > face.logit):
                    face = other
                else:
                    self._det_score = score
        self._prev = None if face is None else face.points
        if face is not None:
            self._last_box = face.box
        return face, num_faces

    def _start(self, image: np.ndarray, dets: Detections) -> _Face | None:
        """The first acceptable mesh over the detections, most likely primary face first."""
        cfg = self.config
        for k in self._preference(dets, image.shape[1], image.shape[0]):
            roi = roi_from_detection(dets.keypoints[k], dets.boxes[k], cfg.roi_scale_detection)
            face = self._accept(image, self.mesh.run(image, roi))
            if face is not None:
                self._det_score = float(dets.scores[k])
                return face
        return None

    def _accept(self, image: np.ndarray, mesh: MeshResult) -> _Face | None:
        """Iris + checks on a mesh result; None when the face is lost or implausible."""
        cfg = self.config
        if not mesh.presence >= cfg.min_presence or not np.isfinite(mesh.points).all():
            return None
        lo, hi = mesh.points.min(0), mesh.points.max(0)
        h, w = image.shape[:2]
        centre = 0.5 * (lo + hi)
        if (hi - lo).min() < cfg.min_box_px or not (0 <= centre[0] <= w and 0 <= centre[1] <= h):
            return None
        if cfg.with_iris:
            iris_pts, iris_z = self.iris.run(image, mesh.points)
        else:
            iris_pts, iris_z = np.full((2, 5, 2), np.nan), np.full((2, 5), np.nan)
        points, z = assemble_478(mesh.points, mesh.z, iris_pts, iris_z)
        doubt = ""
        if cfg.plausibility.enabled:
            report = check_face(points, cfg.plausibility, mesh.logit)
            if not report.ok:
                self._rejected = self._rejected or report.reason
                return None
            doubt = report.doubt
        return _Face(points, z, float(mesh.presence), np.concatenate([lo, hi]), float(mesh.logit), doubt)

    def _preference(self, dets: Detections, width: int, height: int) -> list[int]:
        """Detection indices, most likely primary face first."""
        if len(dets) == 0:
            return []
        centres = 0.5 * (dets.boxes[:, :2] + dets.boxes[:, 2:])
        if self._last_box is not None:
            iou = box_iou(self._last_box, dets.boxes)
            last_c = 0.5 * (self._last_box[:2] + self._last_box[2:])
            dist = np.linalg.norm(centres - last_c, axis=1)
            matched = iou >= self.config.min_match_iou
            # matched ones by IoU first, then the rest by distance to the last box
            key = np.where(matched, -iou, dist + 1.0)
            return [int(k) for k in np.argsort(key, kind="stable")]
        area = np.prod(dets.boxes[:, 2:] - dets.boxes[:, :2], axis=1)
        off = np.linalg.norm(centres - np.array([width, height]) / 2.0, axis=1)
        off = off / (0.5 * np.hypot(width, height))
        rank = area * (1.0 - self.config.centre_weight * np.clip(off, 0.0, 1.0))
        return [int(k) for k in np.argsort(-rank, kind="stable")]

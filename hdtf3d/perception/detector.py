"""BlazeFace face detection (MediaPipe's short- and full-range models), decoded in numpy.

Re-implements SsdAnchorsCalculator, TensorsToDetectionsCalculator (XYWH boxes, 6 keypoints,
sigmoid scores with clipping) and the weighted NonMaxSuppressionCalculator of
mediapipe/modules/face_detection/face_detection.pbtxt.  Keypoints: 0 right eye (the subject's, on
the image left), 1 left eye, 2 nose tip, 3 mouth centre, 4 right ear tragion, 5 left ear tragion.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hdtf3d.perception.config import DetectorConfig
from hdtf3d.perception.roi import apply_affine, invert_affine, letterbox_affine, warp
from hdtf3d.perception.runtime import TfliteModel

MIN_SCALE = 0.1484375
MAX_SCALE = 0.75
#: SSD layer strides and whether an interpolated-scale anchor is added per cell, per model
FULL_RANGE_STRIDES = (4,)
SHORT_RANGE_STRIDES = (8, 16, 16, 16)


@dataclass(frozen=True)
class Detections:
    """Faces found in one frame, best first.

    boxes: (K, 4) float64 xyxy frame pixels.  keypoints: (K, 6, 2) frame pixels.  scores: (K,).
    """

    boxes: np.ndarray
    keypoints: np.ndarray
    scores: np.ndarray

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    def turned_180(self, width: int, height: int) -> Detections:
        """These detections, made on the frame turned by 180 deg, in the frame's own pixels."""
        size = np.array([width, height], np.float64)
        boxes = np.concatenate([size - self.boxes[:, 2:], size - self.boxes[:, :2]], axis=1)
        return Detections(boxes, size - self.keypoints, self.scores)

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 4)), np.zeros((0, 6, 2)), np.zeros((0,)))


def ssd_anchors(input_size: int, strides: tuple[int, ...], interpolated: bool) -> np.ndarray:
    """Anchor centres ``(N, 2)`` in [0, 1] (x, y), MediaPipe's order (fixed anchor size 1).

    Layers sharing a stride are merged: each cell then holds one anchor per (layer, aspect) pair;
    with ``interpolated`` every layer contributes two anchors (aspect 1 and the interpolated one).
    """
    centres = []
    i = 0
    while i < len(strides):
        j = i
        while j < len(strides) and strides[j] == strides[i]:
            j += 1
        per_cell = (j - i) * (2 if interpolated else 1)
        fm = int(np.ceil(input_size / strides[i]))
        ys, xs = np.meshgrid((np.arange(fm) + 0.5) / fm, (np.arange(fm) + 0.5) / fm, indexing="ij")
        grid = np.stack([xs.ravel(), ys.ravel()], axis=1)
        centres.append(np.repeat(grid, per_cell, axis=0))
        i = j
    return np.concatenate(centres, axis=0)


def decode_boxes(raw: np.ndarray, anchors: np.ndarray, input_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Raw regressors ``(N, 16)`` → boxes ``(N, 4)`` xyxy and keypoints ``(N, 6, 2)``, in [0, 1]."""
    centre = raw[:, 0:2] / input_size + anchors
    half = 0.5 * raw[:, 2:4] / input_size
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    keypoints = raw[:, 4:16].reshape(-1, 6, 2) / input_size + anchors[:, None, :]
    return boxes, keypoints


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes ``a (4,)`` against ``b (K, 4)``, xyxy → ``(K,)``."""
    lo = np.maximum(a[:2], b[:, :2])
    hi = np.minimum(a[2:], b[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=1)
    area_a = np.prod(a[2:] - a[:2])
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=1)
    union = area_a + area_b - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def weighted_nms(
    boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray, iou_threshold: float
) -> Detections:
    """MediaPipe's WEIGHTED non-max suppression.

    Repeatedly take the best remaining box; all remaining boxes overlapping it by IoU >
    ``iou_threshold`` (itself included) are merged into a score-weighted mean of their box corners
    and keypoints, keeping the best score.  boxes (N, 4), keypoints (N, 6, 2), scores (N,).
    """
    order = np.argsort(-scores, kind="stable")
    boxes, keypoints, scores = boxes[order], keypoints[order], scores[order]
    remaining = np.arange(scores.shape[0])
    out_b, out_k, out_s = [], [], []
    while remaining.size:
        iou = box_iou(boxes[remaining[0]], boxes[remaining])
        member = remaining[iou > iou_threshold]
        if member.size == 0:  # degenerate (zero-area) box: keep it alone
            member = remaining[:1]
        w = scores[member]
        out_b.append((boxes[member] * w[:, None]).sum(0) / w.sum())
        out_k.append((keypoints[member] * w[:, None, None]).sum(0) / w.sum())
        out_s.append(scores[remaining[0]])
        remaining = remaining[~np.isin(remaining, member)]
    if not out_s:
        return Detections.empty()
    return Detections(np.stack(out_b), np.stack(out_k), np.asarray(out_s))


class FaceDetector:
    """One BlazeFace model with its anchors; ``detect(image)`` → ``Detections`` in frame pixels."""

    def __init__(self, model: TfliteModel, full_range: bool, config: DetectorConfig) -> None:
        self.model = model
        self.size = model.input_hw[0]
        strides = FULL_RANGE_STRIDES if full_range else SHORT_RANGE_STRIDES
        self.anchors = ssd_anchors(self.size, strides, interpolated=not full_range)
        self.min_score = config.min_score_full if full_range else config.min_score_short
        self.config = config
        if self.anchors.shape[0] * 16 not in [int(np.prod(s)) for s in model.output_shapes]:
            from hdtf3d.errors import AssetError

            raise AssetError(model.path, f"regressor output does not match {self.anchors.shape[0]} anchors")

    def detect(self, image: np.ndarray) -> Detections:
        """Faces in ``image (H, W, 3)`` uint8 RGB (whole frame, letterboxed, input in [-1, 1])."""
        h, w = image.shape[:2]
        affine = letterbox_affine(w, h, self.size)
        factor = self.size / max(w, h)
        src = image
        if factor < 0.5:  # pre-shrink with area averaging so the bilinear warp does not alias
            sw, sh = max(1, round(w * factor * 2)), max(1, round(h * factor * 2))
            src = cv2.resize(image, (sw, sh), interpolation=cv2.INTER_AREA)
            affine = affine @ np.array([[w / sw, 0, 0], [0, h / sh, 0], [0, 0, 1.0]])
        tensor = warp(src, affine, self.size, self.size, border="zero", half_pixel=False).astype(np.float32)
        tensor = tensor[None] / 127.5 - 1.0
        outs = self.model.run(tensor)
        n = self.anchors.shape[0]
        raw = self.model.output_by_size(outs, n * 16).reshape(n, 16)
        logits = np.clip(self.model.output_by_size(outs, n), -self.config.score_clip, self.config.score_clip)
        scores = 1.0 / (1.0 + np.exp(-logits.astype(np.float64)))
        keep = scores >= self.min_score
        if not keep.any():
            return Detections.empty()
        boxes, kps = decode_boxes(raw[keep].astype(np.float64), self.anchors[keep], self.size)
        dets = weighted_nms(boxes, kps, scores[keep], self.config.nms_iou)
        to_frame = invert_affine(letterbox_affine(w, h, self.size))
        corners = apply_affine(dets.boxes.reshape(-1, 2, 2) * self.size, to_frame).reshape(-1, 4)
        kps_px = apply_affine(dets.keypoints * self.size, to_frame)
        return Detections(corners, kps_px, dets.scores)

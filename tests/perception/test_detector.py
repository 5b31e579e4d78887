"""BlazeFace post-processing: anchors, box decode, weighted NMS; the detector against MediaPipe."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from hdtf3d.perception import DetectorConfig, PerceptionModels
from hdtf3d.perception.detector import (
    FULL_RANGE_STRIDES,
    SHORT_RANGE_STRIDES,
    FaceDetector,
    box_iou,
    decode_boxes,
    ssd_anchors,
    weighted_nms,
)
from hdtf3d.types import FrameBatch

ReadFrames = Callable[[Path, int], FrameBatch]
REF = Path(__file__).parent / "fixtures" / "mediapipe_ref_demo.npz"


def test_anchor_layout_matches_model_outputs() -> None:
    full = ssd_anchors(192, FULL_RANGE_STRIDES, interpolated=False)
    short = ssd_anchors(128, SHORT_RANGE_STRIDES, interpolated=True)
    assert full.shape == (2304, 2) and short.shape == (896, 2)
    np.testing.assert_allclose(full[0], [0.5 / 48, 0.5 / 48])
    np.testing.assert_allclose(full[1], [1.5 / 48, 0.5 / 48])  # x runs fastest
    # short range: 16x16 cells x 2 anchors, then 8x8 cells x 6 anchors (three stride-16 layers merged)
    np.testing.assert_allclose(short[0], short[1])
    np.testing.assert_allclose(short[512], [0.5 / 8, 0.5 / 8])
    np.testing.assert_allclose(short[512 + 5], short[512])
    np.testing.assert_allclose(short[512 + 6], [1.5 / 8, 0.5 / 8])


def test_decode_recovers_boxes_and_keypoints() -> None:
    anchors = np.array([[0.25, 0.5], [0.75, 0.25]])
    raw = np.zeros((2, 16))
    raw[0, :4] = [19.2, -9.6, 38.4, 57.6]  # dx, dy, w, h in input pixels (192)
    raw[0, 4:6] = [9.6, 0.0]
    boxes, kps = decode_boxes(raw, anchors, 192)
    np.testing.assert_allclose(boxes[0], [0.25, 0.3, 0.45, 0.6], atol=1e-12)
    np.testing.assert_allclose(kps[0, 0], [0.3, 0.5], atol=1e-12)
    np.testing.assert_allclose(kps[1], np.tile(anchors[1], (6, 1)), atol=1e-12)


def test_weighted_nms_merges_overlaps_by_score() -> None:
    boxes = np.array([[0.0, 0.0, 1.0, 1.0], [0.1, 0.0, 1.1, 1.0], [5.0, 5.0, 6.0, 6.0]])
    kps = np.zeros((3, 6, 2))
    kps[1] += 1.0
    scores = np.array([0.9, 0.3, 0.8])
    out = weighted_nms(boxes, kps, scores, 0.3)
    assert len(out) == 2
    np.testing.assert_allclose(out.scores, [0.9, 0.8])
    np.testing.assert_allclose(out.boxes[0], [0.025, 0.0, 1.025, 1.0], atol=1e-12)
    np.testing.assert_allclose(out.keypoints[0], 0.25, atol=1e-12)
    np.testing.assert_allclose(out.boxes[1], boxes[2])
    np.testing.assert_allclose(box_iou(boxes[0], boxes[:2]), [1.0, 0.9 / 1.1])


def test_full_range_detection_matches_mediapipe(
    models: PerceptionModels, demo_clip: Path, read_frames: ReadFrames
) -> None:
    """Reference from MediaPipe 0.10.21's own FaceDetection(model_selection=1) on frame 0."""
    ref = np.load(REF)
    frame = read_frames(demo_clip, 1).images[0]
    dets = FaceDetector(models.detector_full, True, DetectorConfig()).detect(frame)
    assert len(dets) == 1
    assert abs(dets.scores[0] - float(ref["det_score"])) < 0.01
    np.testing.assert_allclose(dets.boxes[0], ref["det_box"], atol=1.5)  # pixels, 512x512 frame
    np.testing.assert_allclose(dets.keypoints[0], ref["det_keypoints"], atol=1.5)


def test_blank_and_noise_have_no_detections(models: PerceptionModels) -> None:
    rng = np.random.default_rng(0)
    cfg = DetectorConfig()
    for img in (np.zeros((480, 640, 3), np.uint8), rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)):
        for full, model in ((True, models.detector_full), (False, models.detector_short)):
            assert len(FaceDetector(model, full, cfg).detect(img)) == 0

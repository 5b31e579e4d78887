"""Encoder crops: DECA/EMOCA box rule, the affine maps frame pixels into the crop, no-face frames."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from hdtf3d.perception import CropConfig, FaceTracker, PerceptionModels, make_encoder_crops
from hdtf3d.perception.crop import IBUG68_FROM_MEDIAPIPE, box_points, crop_rects, ibug68_from_mediapipe
from hdtf3d.perception.roi import apply_affine
from hdtf3d.types import FaceTrack, FrameBatch


def _track(landmarks: np.ndarray, found: np.ndarray) -> FaceTrack:
    b = landmarks.shape[0]
    nan = np.full(b, np.nan, np.float32)
    return FaceTrack(found, np.full((b, 4), np.nan, np.float32), nan, np.full(b, -1, np.int16),
                     landmarks.astype(np.float32), np.full((b, 478), np.nan, np.float32), nan)


def test_crop_rect_follows_deca_rule() -> None:
    lm = np.zeros((1, 478, 2))
    lm[0, :, 0] = np.linspace(100.0, 200.0, 478)  # box 100 wide, 60 high
    lm[0, :, 1] = np.linspace(50.0, 110.0, 478)
    centre, side = crop_rects(lm, CropConfig())
    np.testing.assert_allclose(centre, [[150.0, 80.0]])
    np.testing.assert_allclose(side, [80.0 * 1.1 * 1.25])
    _, side_max = crop_rects(lm, CropConfig(box_side="max", box_factor=1.0))
    np.testing.assert_allclose(side_max, [125.0])


def test_crop_content_matches_affine() -> None:
    """On a smooth synthetic image the crop pixel at A(p) equals the frame value at p."""
    h, w = 300, 400
    yy, xx = np.mgrid[0:h, 0:w] + 0.5  # pixel centres, continuous convention
    img = np.stack([xx * 0.5, yy * 0.7, (xx + yy) * 0.25], axis=-1).astype(np.uint8)
    lm = np.stack(np.meshgrid(np.linspace(150, 250, 26), np.linspace(100, 220, 18)), -1).reshape(-1, 2)[:478]
    frames = FrameBatch(np.stack([img, img]), np.zeros(2), np.arange(2))
    crops = make_encoder_crops(frames, _track(np.stack([lm, lm]), np.array([True, False])))
    assert crops.images.shape == (2, 224, 224, 3) and crops.images.dtype == np.float32
    assert crops.valid.tolist() == [True, False]
    assert not crops.images[1].any() and np.isnan(crops.affine[1]).all()
    # crop pixel centre (i + 0.5, j + 0.5) back in the frame: value = the synthetic formula
    crop_probe = np.array([[20.5, 30.5], [112.5, 112.5], [200.5, 180.5]])
    a = crops.affine[0]
    lin_inv = np.linalg.inv(a[:, :2])
    frame_pts = (crop_probe - a[:, 2]) @ lin_inv.T
    for (u, v), (x, y) in zip(crop_probe, frame_pts, strict=True):
        expected = np.array([x * 0.5, y * 0.7, (x + y) * 0.25]) / 255.0
        got = crops.images[0, int(v), int(u)]
        np.testing.assert_allclose(got, expected, atol=1.5 / 255.0)
    mapped = apply_affine(lm, a)
    assert mapped.min() > 0 and mapped.max() < 224


def test_real_landmarks_map_into_crop(models: PerceptionModels, demo_clip: Path,
                                      read_frames: Callable[[Path, int], FrameBatch]) -> None:
    frames = read_frames(demo_clip, 3)
    track = FaceTracker(models).run(frames)
    crops = make_encoder_crops(frames, track, CropConfig())
    assert crops.valid.all()
    points = ibug68_from_mediapipe(track.landmarks.astype(np.float64))
    mapped = apply_affine(points, crops.affine)
    assert (mapped > 0).all() and (mapped < 224).all()
    # the face fills the crop like DECA's: 68-point box mean side = 224 / (1.1 * 1.25) pixels
    side = (mapped.max(1) - mapped.min(1)).mean(1)
    np.testing.assert_allclose(side, 224 / (1.1 * 1.25), rtol=1e-6)


def test_ibug68_box_vs_all_points_on_the_demo_clip(models: PerceptionModels, demo_clip: Path,
                                                   read_frames: Callable[[Path, int], FrameBatch]) -> None:
    """The measured difference the README quotes (all 200 frames: the 478-point box is 8.1 % larger,
    1.069-1.095, and its centre 5.2 % of the side higher); checked here on 20 frames."""
    frames = read_frames(demo_clip, 20)
    lm = FaceTracker(models).run(frames).landmarks.astype(np.float64)
    assert ibug68_from_mediapipe(lm).shape == (20, 68, 2) and len(IBUG68_FROM_MEDIAPIPE) == 68
    c68, s68 = crop_rects(box_points(lm, CropConfig()), CropConfig())
    c_all, s_all = crop_rects(box_points(lm, CropConfig(box_points="all")), CropConfig())
    ratio, up = s_all / s68, (c68[:, 1] - c_all[:, 1]) / s68
    assert 1.06 < ratio.mean() < 1.10, ratio.mean()
    assert 0.04 < up.mean() < 0.065, up.mean()
    assert np.abs(c68[:, 0] - c_all[:, 0]).max() < 0.01 * s68.min()  # no sideways shift

"""Affine ROI geometry: exact maps, inverses, flips and the pixel convention of ``warp``."""

from __future__ import annotations

import numpy as np

from hdtf3d.perception.roi import (
    RotatedRect,
    apply_affine,
    invert_affine,
    rect_from_points,
    rect_to_affine,
    warp,
)


def test_rect_affine_maps_corners_and_centre() -> None:
    rect = RotatedRect(100.0, 50.0, 40.0, 40.0, np.deg2rad(30.0))
    a = rect_to_affine(rect, 192, 192)
    c, s = np.cos(rect.rotation), np.sin(rect.rotation)
    right_mid = np.array([[100.0 + 20 * c, 50.0 + 20 * s]])
    np.testing.assert_allclose(apply_affine(np.array([[100.0, 50.0]]), a), [[96.0, 96.0]], atol=1e-9)
    np.testing.assert_allclose(apply_affine(right_mid, a), [[192.0, 96.0]], atol=1e-9)
    flipped = rect_to_affine(rect, 192, 192, flip=True)
    np.testing.assert_allclose(apply_affine(right_mid, flipped), [[0.0, 96.0]], atol=1e-9)


def test_invert_affine_round_trip() -> None:
    rng = np.random.default_rng(1)
    a = rect_to_affine(RotatedRect(10.0, 20.0, 7.0, 7.0, 1.1), 64, 64, flip=True)
    p = rng.uniform(-50, 50, (5, 2))
    np.testing.assert_allclose(apply_affine(apply_affine(p, a), invert_affine(a)), p, atol=1e-9)


def test_rect_from_points_rotation_and_square_long() -> None:
    pts = np.array([[0.0, 0.0], [10.0, 4.0]])
    r = rect_from_points(pts, pts[0], pts[1], scale=2.0)
    assert (r.cx, r.cy) == (5.0, 2.0)
    assert r.width == r.height == 20.0
    np.testing.assert_allclose(r.rotation, np.arctan2(4.0, 10.0))


def test_warp_half_pixel_convention() -> None:
    """Integer-shift crop with half_pixel reproduces the pixels exactly; a 2x downscale averages."""
    img = np.arange(16 * 16 * 3, dtype=np.float32).reshape(16, 16, 3)
    a = rect_to_affine(RotatedRect(8.0, 8.0, 8.0, 8.0, 0.0), 8, 8)  # frame [4, 12)^2 -> crop [0, 8)^2
    np.testing.assert_allclose(warp(img, a, 8, 8), img[4:12, 4:12], atol=1e-3)
    half = rect_to_affine(RotatedRect(8.0, 8.0, 16.0, 16.0, 0.0), 8, 8)
    expected = 0.25 * (img[0::2, 0::2] + img[1::2, 0::2] + img[0::2, 1::2] + img[1::2, 1::2])
    np.testing.assert_allclose(warp(img, half, 8, 8), expected, atol=1e-2)

"""Plausibility check: real faces pass (any in-plane rotation/scale); broken geometry is rejected."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from hdtf3d.perception import FaceTracker, PerceptionModels, PlausibilityConfig
from hdtf3d.perception.plausibility import EYE_A, EYE_RING_A, IRIS_CENTRES, MOUTH, NOSE_TIP, check_face
from hdtf3d.types import FrameBatch


@pytest.fixture
def real_points(models: PerceptionModels, demo_clip: Path,
                read_frames: Callable[[Path, int], FrameBatch]) -> np.ndarray:
    track = FaceTracker(models).run(read_frames(demo_clip, 1))
    assert track.found[0]
    return track.landmarks[0].astype(np.float64)


def _similarity(points: np.ndarray, angle: float, scale: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return (points - 256.0) @ (scale * np.array([[c, -s], [s, c]])).T + 100.0


def test_real_face_passes_under_rotation_and_scale(real_points: np.ndarray) -> None:
    cfg = PlausibilityConfig()
    for angle in np.deg2rad([0.0, 35.0, 90.0, 180.0, -120.0]):
        for scale in (0.2, 1.0, 3.0):
            report = check_face(_similarity(real_points, angle, scale), cfg)
            assert report.ok, (angle, scale, report)
    assert check_face(real_points, cfg).iris_inside == 2


def test_broken_geometry_is_rejected(real_points: np.ndarray) -> None:
    cfg = PlausibilityConfig()
    eye_line_y = real_points[list(EYE_A)].mean(0)[1]
    cases = {}
    up = real_points.copy()  # mouth moved above the eyes
    up[list(MOUTH), 1] = 2 * eye_line_y - up[list(MOUTH), 1]
    cases["mouth below the eyes"] = up
    nose = real_points.copy()  # nose tip pushed far down, below the mouth
    nose[NOSE_TIP, 1] += 3 * (real_points[MOUTH[0], 1] - eye_line_y)
    cases["nose below the eyes"] = nose
    wide = real_points.copy()  # a snout-like face: cheeks far apart relative to the eyes
    centre_x = wide[:, 0].mean()
    wide[[234, 454], 0] = centre_x + 3.0 * (wide[[234, 454], 0] - centre_x)
    cases["face width / eye distance"] = wide
    iris = real_points.copy()  # both irises outside the eye openings
    iris[list(IRIS_CENTRES), 1] += 0.6 * (real_points[MOUTH[0], 1] - eye_line_y)
    cases["iris inside the eye opening"] = iris
    squint = real_points.copy()  # one eye collapsed to a point
    squint[list(EYE_RING_A)] = squint[list(EYE_RING_A)].mean(0)
    cases["eye widths"] = squint
    for expected, pts in cases.items():
        report = check_face(pts, cfg)
        assert not report.ok and report.reason == expected, (expected, report)


def test_iris_check_skipped_without_iris(real_points: np.ndarray) -> None:
    pts = real_points.copy()
    pts[468:] = np.nan
    assert check_face(pts, PlausibilityConfig()).ok

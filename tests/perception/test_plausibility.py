"""Plausibility check: real faces pass (any in-plane rotation/scale); broken geometry and low face-presence
logits are rejected or doubted, and the tracker and the footer stats say why."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from hdtf3d.fitting.clip_tail import plausibility_stats
from hdtf3d.perception import FaceTracker, PerceptionConfig, PerceptionModels, PlausibilityConfig
from hdtf3d.perception import plausibility as pl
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


def test_presence_logit_rejects_doubts_or_accepts(real_points: np.ndarray) -> None:
    """Known answers: below min_presence_logit rejected, below confident_presence_logit doubtful."""
    cfg = PlausibilityConfig(min_presence_logit=2.0, confident_presence_logit=16.0)
    cases = {1.5: (False, pl.REASON_PRESENCE, ""), 2.0: (True, "", pl.REASON_DOUBTFUL),
             9.1: (True, "", pl.REASON_DOUBTFUL), 16.0: (True, "", ""), 25.0: (True, "", "")}
    for logit, (ok, reason, doubt) in cases.items():
        report = check_face(real_points, cfg, logit)
        assert (report.ok, report.reason, report.doubt) == (ok, reason, doubt), logit
        assert report.presence_logit == logit
    # no logit given (NaN): only the geometry counts, never doubtful
    report = check_face(real_points, cfg)
    assert report.ok and report.doubt == "" and np.isnan(report.presence_logit)
    # a geometric failure keeps its own reason and is never merely 'doubtful'
    broken = real_points.copy()
    broken[list(EYE_RING_A)] = broken[list(EYE_RING_A)].mean(0)
    report = check_face(broken, cfg, 10.0)
    assert not report.ok and report.reason == "eye widths" and report.doubt == ""
    assert set(pl.REASONS) >= {pl.REASON_PRESENCE, pl.REASON_DOUBTFUL, "eye widths", "nose below the eyes"}


def test_tracker_records_why_a_face_was_rejected_or_doubted(
    models: PerceptionModels, demo_clip: Path, read_frames: Callable[[Path, int], FrameBatch]
) -> None:
    """The real demo face (logit about 25) under thresholds above and below it: rejected with the
    reason (no landmarks), kept as doubtful, or accepted with no reason."""
    frames = read_frames(demo_clip, 2)
    plain = FaceTracker(models).run(frames)
    assert plain.found.all() and (plain.implausible_reason == "").all()
    assert plain.presence_logit is not None and (plain.presence_logit > 16.0).all()
    strict = PerceptionConfig(plausibility=PlausibilityConfig(min_presence_logit=1000.0))
    rejected = FaceTracker(models, strict).run(frames)
    assert not rejected.found.any() and np.isnan(rejected.landmarks).all()
    assert list(rejected.implausible_reason) == [pl.REASON_PRESENCE] * 2
    wary = PerceptionConfig(plausibility=PlausibilityConfig(confident_presence_logit=1000.0))
    doubted = FaceTracker(models, wary).run(frames)
    assert doubted.found.all() and list(doubted.implausible_reason) == [pl.REASON_DOUBTFUL] * 2
    np.testing.assert_array_equal(doubted.landmarks, plain.landmarks)


def test_plausibility_stats_counts_frames_per_reason() -> None:
    found = np.array([False, False, True, True, False, True])
    doubt = pl.REASON_DOUBTFUL
    reasons = np.array([pl.REASON_PRESENCE, "nose below the eyes", doubt, "", "", doubt], object)
    assert plausibility_stats(found, reasons) == {
        "rejected": {pl.REASON_PRESENCE: 1, "nose below the eyes": 1},
        "low_confidence": {pl.REASON_DOUBTFUL: 2},
    }
    assert plausibility_stats(found, np.full(6, "", object)) == {"rejected": {}, "low_confidence": {}}

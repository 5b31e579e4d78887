"""Per-clip identity: robust to outlier frames, honours validity and confidence."""

from __future__ import annotations

import numpy as np
import pytest

from hdtf3d.errors import NoFaceError
from hdtf3d.fitting.identity import clip_identity, weighted_median


def test_clip_identity_ignores_outliers_invalid_and_weak_frames() -> None:
    rng = np.random.default_rng(0)
    truth = rng.normal(size=100)
    values = truth + rng.normal(scale=0.05, size=(200, 100))
    values[:30] += 5.0  # 15% wild frames (occlusion, profile views)
    valid = np.ones(200, bool)
    valid[30:60] = False
    values[30:60] = np.nan
    confidence = np.ones(200)
    confidence[60:70] = 0.1
    values[60:70] = -9.0  # low-confidence frames with garbage: not used
    est = clip_identity(values, valid, confidence)
    assert np.max(np.abs(est - truth)) < 0.05
    assert np.max(np.abs(np.mean(values[70:], axis=0) - truth)) < 0.05  # sanity of the synthetic data


def test_weighted_median_matches_numpy_and_respects_weights() -> None:
    x = np.random.default_rng(1).normal(size=(9, 4))
    np.testing.assert_allclose(weighted_median(x, np.ones(9)), np.median(x, axis=0))
    np.testing.assert_allclose(weighted_median(x[:8], np.ones(8)), np.median(x[:8], axis=0))
    w = np.ones(9)
    w[0] = 100.0
    np.testing.assert_allclose(weighted_median(x, w), x[0])


def test_no_confident_frame_raises() -> None:
    with pytest.raises(NoFaceError):
        clip_identity(np.zeros((5, 3)), np.zeros(5, bool))

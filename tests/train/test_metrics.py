"""Paper metrics (eqs. 17-18) on hand-made vertex arrays with known answers (exact to 1e-12)."""

from __future__ import annotations

import numpy as np
import pytest

from hdtf3d.train.metrics import distance_error, mean_metrics, velocity_error, window_metrics


def test_distance_error_constant_offset() -> None:
    gt = np.random.default_rng(0).normal(size=(12, 2, 3))
    pred = gt + np.array([0.3, 0.4, 0.0])  # every vertex off by 0.5
    # per frame the flattened (2, 3) difference has norm sqrt(2 * 0.25)
    assert distance_error(pred, gt) == pytest.approx(np.sqrt(0.5), abs=1e-12)
    assert velocity_error(pred, gt) == pytest.approx(0.0, abs=1e-12)


def test_distance_error_mean_over_frames() -> None:
    gt = np.zeros((4, 1, 3))
    pred = np.zeros((4, 1, 3))
    pred[:, 0, 0] = [0.0, 1.0, 2.0, 3.0]
    assert distance_error(pred, gt) == pytest.approx(1.5, abs=1e-12)


def test_velocity_error_linear_drift() -> None:
    t, k, d = 12, 3, 0.01
    gt = np.ones((t, k, 3))
    pred = gt.copy()
    pred[..., 2] += d * np.arange(t)[:, None]  # every vertex moves d per frame along z
    # ||dV|| over the window = d * sqrt((T-1) * K), divided by T-1
    expected = d * np.sqrt((t - 1) * k) / (t - 1)
    assert velocity_error(pred, gt) == pytest.approx(expected, abs=1e-12)


def test_window_and_mean_metrics() -> None:
    gt = np.zeros((3, 5, 3))
    pred = gt.copy()
    pred[:, :2, 1] = 2.0  # two "lip" vertices off by 2
    w = window_metrics(pred[:, :2], gt[:, :2], pred, gt)
    assert w["LDE"] == pytest.approx(np.sqrt(8.0)) and w["EDE"] == pytest.approx(np.sqrt(8.0))
    assert w["LVE"] == 0.0 and w["EVE"] == 0.0
    m = mean_metrics([w, {k: 0.0 for k in w}])
    assert m["LDE"] == pytest.approx(np.sqrt(8.0) / 2)


def test_metric_shape_errors() -> None:
    with pytest.raises(ValueError):
        distance_error(np.zeros((3, 2, 3)), np.zeros((3, 3, 3)))
    with pytest.raises(ValueError):
        velocity_error(np.zeros((1, 2, 3)), np.zeros((1, 2, 3)))


def test_per_vertex_mm_reading() -> None:
    gt = np.zeros((4, 2, 3))
    pred = gt.copy()
    pred[:, 0, 0] = 0.003  # one of two vertices 3 mm off, the other exact
    w = window_metrics(pred, gt, pred, gt)
    assert w["LDE_mm"] == pytest.approx(1.5, abs=1e-9)  # mean over vertices: (3 + 0) / 2 mm
    assert w["LDE"] == pytest.approx(0.003, abs=1e-12)  # paper: norm of the flattened set
    assert w["LVE_mm"] == pytest.approx(0.0, abs=1e-12)
    drift = gt.copy()
    drift[:, :, 2] = 0.001 * np.arange(4)[:, None]  # every vertex moves 1 mm per frame
    assert window_metrics(drift, gt, drift, gt)["EVE_mm"] == pytest.approx(1.0, abs=1e-9)


def test_pearson_r() -> None:
    from hdtf3d.train.metrics import pearson_r

    x = np.arange(10.0)
    assert pearson_r(x, 2 * x + 1) == pytest.approx(1.0)
    assert pearson_r(x, -x) == pytest.approx(-1.0)
    assert np.isnan(pearson_r(np.ones(10), x))  # a still prediction has no correlation

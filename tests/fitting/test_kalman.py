"""Kalman/RTS smoother: equality with a textbook implementation, recovery, gaps, gating, rotations."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.stats import chi2, norm

from hdtf3d.fitting.config import KalmanGroupConfig
from hdtf3d.fitting.kalman import (
    cv_process_std,
    default_group_configs,
    rts_smooth,
    smooth_rotations,
    unwrap_axis_angle,
    wrap_axis_angle,
)
from hdtf3d.fitting.kalman_steps import RiccatiSteps


def textbook_smoother(
    z: np.ndarray, valid: np.ndarray, t: np.ndarray, q: np.ndarray, r: np.ndarray, cfg: KalmanGroupConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Direct Kalman filter + RTS on the stacked 2D state with full matrices (one segment)."""
    n, d = z.shape
    h = np.kron(np.eye(d), np.array([[1.0, 0.0]]))  # (D, 2D)
    rm = np.diag(r**2)
    first = int(np.flatnonzero(valid)[0])
    assert first == 0
    x = np.zeros(2 * d)
    x[0::2] = z[0]
    p = np.diag(np.ravel(np.stack([r**2, q**2 * 1.0], axis=1)))
    thr = chi2.isf(2 * norm.sf(cfg.gate_sigma), d) if cfg.gate_sigma > 0 else math.inf
    xs_f, ps_f, xs_p, ps_p, fs = [x], [p], [x], [p], [np.eye(2 * d)]
    gated = np.zeros(n, bool)
    run = 0
    for k in range(1, n):
        dt = t[k] - t[k - 1]
        f = np.kron(np.eye(d), np.array([[1.0, dt], [0.0, 1.0]]))
        qm = np.kron(np.diag(q**2), np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]))
        x = f @ x
        p = f @ p @ f.T + qm
        xs_p.append(x)
        ps_p.append(p)
        fs.append(f)
        if valid[k]:
            s = h @ p @ h.T + rm
            nu = z[k] - h @ x
            d2 = nu @ np.linalg.solve(s, nu)
            if d2 > thr and run < cfg.max_consecutive_gated:
                gated[k] = True
                run += 1
            else:
                run = 0
                gain = p @ h.T @ np.linalg.inv(s)
                x = x + gain @ nu
                p = (np.eye(2 * d) - gain @ h) @ p
        xs_f.append(x)
        ps_f.append(p)
    xs = [xs_f[-1]]
    for k in range(n - 2, -1, -1):
        c = ps_f[k] @ fs[k + 1].T @ np.linalg.inv(ps_p[k + 1])
        xs.insert(0, xs_f[k] + c @ (xs[0] - xs_p[k + 1]))
    return np.array(xs)[:, 0::2], gated


def test_matches_textbook_on_long_steady_runs() -> None:
    """Long runs of constant gains take the recursive-filter path (scipy.signal.lfilter)."""
    rng = np.random.default_rng(7)
    n, d = 400, 2
    t = np.arange(n) / 25.0
    z = np.cumsum(rng.normal(scale=0.02, size=(n, d)), axis=0) + rng.normal(scale=0.05, size=(n, d))
    z[250] += 2.0
    valid = np.ones(n, bool)
    valid[150:153] = False
    cfg = KalmanGroupConfig(process_std=cv_process_std(0.05, 0.3), measurement_std=0.05, max_gap_frames=5)
    res = rts_smooth(z, valid, cfg, t)
    ref, ref_gated = textbook_smoother(z, valid, t, np.full(d, cfg.process_std), np.full(d, 0.05), cfg)
    assert np.max(np.abs(res.mean - ref)) <= 1e-9
    np.testing.assert_array_equal(res.gated, ref_gated)
    assert res.gated[250] and res.gated.sum() == 1


@pytest.mark.parametrize("per_dim", [False, True])
def test_memoised_covariances_match_textbook_over_many_gaps(per_dim: bool) -> None:
    """Repeated single-frame drops and gated outliers on float-jittered 25 fps timestamps: the
    memoised covariance states (replayed after every gap, fixed points merged) give the textbook
    result to 1e-9, with a bounded number of distinct states."""
    rng = np.random.default_rng(11)
    n, d = 900, 3
    t = np.arange(n) / 25.0  # np.diff(t) varies in the last bits, like real timestamps
    z = np.cumsum(rng.normal(scale=0.01, size=(n, d)), axis=0) + rng.normal(scale=0.05, size=(n, d))
    valid = np.ones(n, bool)
    valid[45::45] = False  # 19 single-frame drops
    valid[400:403] = False
    z[[200, 610]] += 2.0
    r_std = (0.05, 0.08, 0.05) if per_dim else 0.05
    cfg = KalmanGroupConfig(process_std=cv_process_std(0.05, 0.08), measurement_std=r_std, max_gap_frames=5)
    res = rts_smooth(z, valid, cfg, t)
    q = np.full(d, cfg.process_std)
    ref, ref_gated = textbook_smoother(z, valid, t, q, np.broadcast_to(r_std, (d,)), cfg)
    assert np.max(np.abs(res.mean - ref)) <= 1e-9
    np.testing.assert_array_equal(res.gated, ref_gated)
    assert res.gated[[200, 610]].all()
    steps = RiccatiSteps([cfg.process_std**2], [0.05**2])
    s, dts = 0, [0.04] * n  # the spacing _forward snaps float-jittered dt to
    for k in range(1, n):
        s = steps.step(s, dts[k], bool(valid[k]))
    assert len(steps.cov) < 100, len(steps.cov)  # one re-convergence path, replayed after every drop


def _noisy_trajectory(
    rng: np.random.Generator, n: int, d: int, sigma: float, fps: float = 25.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) / fps
    freqs = rng.uniform(0.2, 1.0, size=d)
    phases = rng.uniform(0, 2 * np.pi, size=d)
    truth = np.sin(2 * np.pi * freqs * t[:, None] + phases)
    return t, truth, truth + rng.normal(scale=sigma, size=truth.shape)


@pytest.mark.parametrize("per_dim", [False, True])
def test_matches_textbook_implementation(per_dim: bool) -> None:
    rng = np.random.default_rng(1)
    n, d = 60, 3
    t = np.cumsum(rng.uniform(0.03, 0.05, size=n))  # variable frame spacing
    t -= t[0]
    z = np.cumsum(rng.normal(scale=0.05, size=(n, d)), axis=0) + rng.normal(scale=0.1, size=(n, d))
    z[[17, 40]] += 3.0  # outliers: gated
    z[48:] += 2.0  # a genuine jump: gated max_consecutive_gated times, then accepted
    valid = np.ones(n, bool)
    valid[[5, 6, 7, 30]] = False  # short gaps
    r_std = (0.1, 0.2, 0.1) if per_dim else 0.1
    cfg = KalmanGroupConfig(process_std=1.5, measurement_std=r_std, gate_sigma=4.0, max_gap_frames=5)
    res = rts_smooth(z, valid, cfg, t)
    ref, ref_gated = textbook_smoother(z, valid, t, np.full(d, 1.5), np.broadcast_to(r_std, (d,)), cfg)
    assert np.max(np.abs(res.mean - ref)) <= 1e-9
    np.testing.assert_array_equal(res.gated, ref_gated)
    assert res.gated[[17, 40]].all()
    m = cfg.max_consecutive_gated
    assert res.gated[48 : 48 + m].all() and not res.gated[48 + m]
    np.testing.assert_array_equal(res.filled, ~valid)


def test_smoother_halves_error_and_fills_short_gaps() -> None:
    rng = np.random.default_rng(2)
    sigma = 0.2
    t, truth, z = _noisy_trajectory(rng, 500, 20, sigma)
    valid = np.ones(500, bool)
    valid[100:106] = False  # 6-frame gap: filled
    valid[300:340] = False  # 40-frame gap: left NaN
    cfg = KalmanGroupConfig(process_std=cv_process_std(sigma, 0.15), measurement_std=sigma, max_gap_frames=12)
    res = rts_smooth(z, valid, cfg, t)
    raw_rmse = np.sqrt(np.mean((z[valid] - truth[valid]) ** 2))
    smooth_rmse = np.sqrt(np.mean((res.mean[valid] - truth[valid]) ** 2))
    assert smooth_rmse * 2.0 <= raw_rmse, (raw_rmse, smooth_rmse)
    assert res.filled[100:106].all() and not res.filled[valid].any()
    assert np.max(np.abs(res.mean[100:106] - truth[100:106])) < 2 * sigma
    assert np.isnan(res.mean[300:340]).all() and not res.filled[300:340].any()
    assert np.isfinite(res.mean[340:]).all()
    assert res.gated.sum() == 0  # no false alarms on clean Gaussian noise at 5 sigma


def test_gating_flags_injected_outliers() -> None:
    rng = np.random.default_rng(3)
    t, truth, z = _noisy_trajectory(rng, 200, 5, 0.05)
    valid = np.ones(200, bool)
    outliers = rng.choice(np.arange(10, 190), size=8, replace=False)
    z[outliers] += rng.choice([-1.0, 1.0], size=(8, 5)) * 1.0  # 20 sigma
    cfg = KalmanGroupConfig(process_std=cv_process_std(0.05, 0.1), measurement_std=0.05)
    res = rts_smooth(z, valid, cfg, t)
    assert set(np.flatnonzero(res.gated)) == set(outliers)
    assert not res.filled.any()
    assert np.sqrt(np.mean((res.mean - truth) ** 2)) < 0.05


def test_leading_and_trailing_gaps() -> None:
    rng = np.random.default_rng(5)
    n, sigma = 120, 0.02
    t = np.arange(n) / 25.0
    truth = 0.3 + 0.5 * t[:, None] * np.array([1.0, -2.0])  # constant velocity
    z = truth + rng.normal(scale=sigma, size=truth.shape)
    valid = np.ones(n, bool)
    valid[:4] = False  # leading gap <= max_gap: extrapolated
    valid[-6:] = False  # trailing gap <= max_gap: predicted
    cfg = KalmanGroupConfig(process_std=cv_process_std(sigma, 0.3), measurement_std=sigma, max_gap_frames=8)
    res = rts_smooth(z, valid, cfg, t)
    assert res.filled[:4].all() and res.filled[-6:].all()
    assert np.max(np.abs(res.mean[~valid] - truth[~valid])) < 3 * sigma
    valid[-20:] = False  # a trailing gap longer than max_gap stays empty
    res = rts_smooth(z, valid, cfg, t)
    assert np.isnan(res.mean[-20:]).all() and not res.filled[-20:].any()


def test_unwrap_and_wrap_axis_angle() -> None:
    angles = np.linspace(2.8, 3.6, 30)  # crosses pi about a fixed axis
    axis = np.array([0.0, 0.6, 0.8])
    true = angles[:, None] * axis
    wrapped = wrap_axis_angle(true)
    assert np.all(np.linalg.norm(wrapped, axis=1) <= np.pi + 1e-12)
    jumps = np.linalg.norm(np.diff(wrapped, axis=0), axis=1)
    assert jumps.max() > 1.0  # the wrapped sequence jumps at pi
    unwrapped = unwrap_axis_angle(wrapped)
    np.testing.assert_allclose(unwrapped, true, atol=1e-12)
    np.testing.assert_allclose(wrap_axis_angle(unwrapped), wrapped, atol=1e-12)
    res = smooth_rotations(wrapped, np.ones(30, bool), default_group_configs()["cam_rotation"])
    assert np.max(np.abs(res.mean - wrapped)) < 5e-3  # no smoothing across the pi jump


def test_default_groups_cover_the_parameter_groups() -> None:
    groups = default_group_configs()
    assert set(groups) == {"expression", "jaw", "neck", "eyes", "cam_rotation", "cam_translation"}
    assert len(groups["cam_translation"].measurement_std) == 3  # type: ignore[arg-type]


def test_benchmark_10k_frames_300_dims() -> None:
    rng = np.random.default_rng(4)
    n, d = 10_000, 300
    z = np.cumsum(rng.normal(scale=0.01, size=(n, d)), axis=0) + rng.normal(scale=0.2, size=(n, d))
    valid = rng.random(n) > 0.02
    cfg = KalmanGroupConfig(process_std=cv_process_std(0.2, 0.1), measurement_std=0.2)
    start = time.perf_counter()
    res = rts_smooth(z, valid, cfg)
    elapsed = time.perf_counter() - start
    print(f"rts_smooth 10k frames x 300 dims: {elapsed * 1e3:.0f} ms")
    assert np.isfinite(res.mean).all()
    assert elapsed < 2.0  # generous: shared CI machines; the typical figure is printed above


def test_stored_gate_thresholds_are_scipys() -> None:
    """The default gate's thresholds are stored (a track then imports no scipy); they must be exactly what
    scipy computes, and any other gate is computed by scipy."""
    from scipy import special

    from hdtf3d.fitting.kalman import _GATE_THRESHOLDS, _gate_threshold

    for (sigma, d), value in _GATE_THRESHOLDS.items():
        assert value == float(special.chdtri(d, 2.0 * special.ndtr(-sigma))), (sigma, d)
    assert _gate_threshold(3.0, 7) == float(special.chdtri(7, 2.0 * special.ndtr(-3.0)))
    assert _gate_threshold(0.0, 3) == float("inf")

"""Whole-clip fitting on synthetic measurements: known camera recovered, failed-fit runs stay valid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hdtf3d.assets.registry import resolve_assets
from hdtf3d.errors import ShardError
from hdtf3d.face_model.loaded import FaceAssets, load_face_assets
from hdtf3d.fitting.clip_measurements import ClipMeasurements
from hdtf3d.fitting.clip_stage import ClipFitConfig, fit_clip
from hdtf3d.fitting.projection import project_points
from hdtf3d.shards.publish import publish_clip
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_shard
from pipelines.shard_out import write_clip_shard
from tests.fitting.conftest import measurements_of

N, SIZE, FOCAL = 60, 512, 800.0
BAD = slice(20, 50)  # 30 frames of garbage landmarks: longer than the smoother's 12-frame gap limit


@pytest.fixture(scope="module")
def face() -> FaceAssets:
    assets = resolve_assets()
    return load_face_assets(assets.path("face_model"), assets.path("mediapipe_embedding"))


def _measurements(face: FaceAssets, scramble: bool) -> tuple[ClipMeasurements, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    t = np.arange(N) / 25.0
    rot = np.column_stack([0.1 * np.sin(t), 0.3 * np.sin(0.7 * t), 0.05 * np.cos(t)])  # up to 17 deg yaw
    trans = np.column_stack([0.01 * np.sin(t), -0.005 * np.ones(N), 0.6 + 0.02 * np.sin(0.5 * t)])
    verts = np.broadcast_to(face.data.v_template, (N, *face.data.v_template.shape))
    lm = project_points(verts, rot, trans, FOCAL, np.array([SIZE / 2, SIZE / 2]))
    lm = lm + rng.normal(0, 0.5, lm.shape)
    if scramble:
        lm[BAD] = rng.uniform(100, 400, lm[BAD].shape)
    lo, hi = lm.min(1), lm.max(1)
    side = (hi - lo).max(1) * 1.25
    scale = 224.0 / side
    affine = np.zeros((N, 2, 3))
    affine[:, 0, 0] = affine[:, 1, 1] = scale
    affine[:, :, 2] = 112.0 - scale[:, None] * (lo + hi) / 2
    arrays = measurements_of(t, np.ones(N, bool), lm, affine, lo, hi)
    return arrays, rot, trans


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees((Rotation.from_rotvec(a).inv() * Rotation.from_rotvec(b)).magnitude())


def test_known_camera_is_recovered(face: FaceAssets) -> None:
    arrays, rot, trans = _measurements(face, scramble=False)
    fitted = fit_clip(arrays, (SIZE, SIZE), face, ClipFitConfig(), "demo")
    cols = fitted.columns
    assert cols["fit_ok"].all()
    assert _angle_deg(cols["cam_rotation"], rot).max() < 1.0
    depth_err = np.abs(cols["cam_translation"] - trans).max(1) / trans[:, 2]
    assert depth_err.max() < 0.02  # focal is estimated from the clip too
    assert abs(fitted.stats["focal_px"] - FOCAL) / FOCAL < 0.03
    assert fitted.stats["residual_median_px"] < 1.0  # 0.5 px noise per coordinate


def test_long_run_of_failed_fits_gives_a_valid_shard(face: FaceAssets, tmp_path: Path) -> None:
    arrays, rot, _ = _measurements(face, scramble=True)
    fitted = fit_clip(arrays, (SIZE, SIZE), face, ClipFitConfig(), "demo")
    cols = fitted.columns
    assert not cols["fit_ok"][25:45].any() and cols["fit_ok"][:20].all() and cols["fit_ok"][50:].all()
    assert cols["low_confidence"][25:45].all()
    assert np.isfinite(cols["pose_neck"]).all() and np.isfinite(cols["expression"]).all()
    assert np.isnan(cols["cam_rotation"][30:40]).all()  # deep inside the failed run: left empty
    assert _angle_deg(cols["cam_rotation"][:15], rot[:15]).max() < 1.0
    md = {
        "clip_id": "synthetic", "hdtf3d_version": "test", "source": {"path": "synthetic", "sha256": "0" * 64},
        "fps": 25.0, "width": SIZE, "height": SIZE, "num_frames": N, "assets": {}, "demo_assets": True,
        "config_hash": "test", "identity": fitted.identity,
        "audio": {"present": False, "file": None, "sample_rate": None, "num_samples": 0},
    }  # fmt: skip
    publish_clip(tmp_path, "synthetic", None,
                 lambda p: write_clip_shard(p, "synthetic", arrays, fitted, (SIZE, SIZE), md))  # fmt: skip
    assert validate_shard(tmp_path / "frames" / "synthetic.parquet") == []
    assert read_shard(tmp_path / "frames" / "synthetic.parquet").num_frames == N
    assert not list(tmp_path.glob(".incoming*"))


def test_invalid_shard_is_not_published(face: FaceAssets, tmp_path: Path) -> None:
    arrays, _, _ = _measurements(face, scramble=False)
    fitted = fit_clip(arrays, (SIZE, SIZE), face, ClipFitConfig(), "demo")
    fitted.columns["expression"][5] = np.nan  # a found frame without expression breaks the contract
    md = {
        "clip_id": "bad", "hdtf3d_version": "test", "source": {"path": "x", "sha256": "0" * 64}, "fps": 25.0,
        "width": SIZE, "height": SIZE, "assets": {}, "demo_assets": True, "config_hash": "t",
        "identity": fitted.identity,
        "audio": {"present": False, "file": None, "sample_rate": None, "num_samples": 0},
    }  # fmt: skip

    with pytest.raises(ShardError, match="refusing to publish an invalid shard: .*expression.*NaN"):
        publish_clip(
            tmp_path, "bad", None, lambda p: write_clip_shard(p, "bad", arrays, fitted, (SIZE, SIZE), md)
        )
    assert not (tmp_path / "frames" / "bad.parquet").exists() and not list(tmp_path.glob(".incoming*"))


def test_encoder_path_recovers_the_camera_and_keeps_the_encoder_values(face: FaceAssets) -> None:
    """Landmark fit off (the paper's pipeline): expression and jaw are the encoders' (here zero, so
    their smoothed values are zero), eye poses zero, the camera still recovered."""
    from dataclasses import replace

    arrays, rot, _ = _measurements(face, scramble=False)
    cfg = ClipFitConfig()
    off = replace(cfg, expression_fit=replace(cfg.expression_fit, enabled=False))
    fitted = fit_clip(arrays, (SIZE, SIZE), face, off, "demo")
    assert fitted.fit_info["expression_source"] == "encoder"
    assert np.array_equal(fitted.expression, np.zeros((N, 50))) and np.array_equal(
        fitted.pose_eye_left, np.zeros((N, 3))
    )
    assert _angle_deg(fitted.cam_rotation, rot).max() < 1.0
    assert fitted.null_columns == ()


def test_encoders_not_run_need_the_landmark_fit(face: FaceAssets) -> None:
    from dataclasses import replace

    arrays, _, _ = _measurements(face, scramble=False)
    cfg = ClipFitConfig()
    off = replace(cfg, expression_fit=replace(cfg.expression_fit, enabled=False))
    with pytest.raises(ValueError, match="landmark fit must be on"):
        fit_clip(arrays, (SIZE, SIZE), face, off, "none")
    fitted = fit_clip(arrays, (SIZE, SIZE), face, cfg, "none")
    assert "expression_encoder" in fitted.null_columns and fitted.identity["albedo"] is None

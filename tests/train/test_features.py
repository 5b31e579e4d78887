"""The trainer's time base and features: 30 fps clips on the 25 fps grid, per-clip mel normalisation,
lip sync at lags, neutral style, and the still mean stored in the checkpoint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hdtf3d.errors import ShardError
from hdtf3d.media.audio import log_mel
from hdtf3d.train.config import DataConfig, TrainConfig
from hdtf3d.train.dataset import ShardWindows
from hdtf3d.train.evaluate import evaluate, train_mean
from hdtf3d.train.features import model_grid, normalise_mel, resample_flags, resample_rows
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.inference import resolve_style, style_names
from hdtf3d.train.lipsync import lag_curve, summarise
from hdtf3d.train.trainer import load_checkpoint, train

from .conftest import DATA, TINY, write_clip


def test_model_grid_and_linear_resampling_recover_a_known_signal() -> None:
    t30 = np.arange(60) / 30.0  # 2 s at 30 fps
    assert model_grid(np.arange(50) / 25.0, 25.0) is None  # already at the model's rate: own frames
    assert model_grid(t30, None) is None
    grid = model_grid(t30, 25.0)
    assert grid is not None and len(grid) == 50 and np.allclose(np.diff(grid), 0.04)
    values = np.stack([1.0 + 2.0 * t30, -t30], 1).astype(np.float32)  # linear in time: exact under lerp
    out = resample_rows(t30, values, grid)
    assert out.dtype == np.float32 and np.allclose(out[:, 0], 1.0 + 2.0 * grid, atol=1e-5)
    assert np.allclose(out[:, 1], -grid, atol=1e-6)
    flags = np.ones(60, bool)
    flags[30] = False  # t = 1.0 s: grid frame 25 sits exactly on it, no other grid frame leans on it
    assert (~resample_flags(t30, flags, grid)).nonzero()[0].tolist() == [25]
    flags[30], flags[31] = True, False  # 1.033 s: grid frame 26 (1.04 s) lies between frames 31 and 32
    assert (~resample_flags(t30, flags, grid)).nonzero()[0].tolist() == [26]
    nan = values.copy()
    nan[30] = np.nan
    assert np.isnan(resample_rows(t30, nan, grid)[25]).all()


def test_clip_normalised_mel_removes_the_gain() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(16000) / 16000
    x = np.sin(2 * np.pi * (200 + 600 * t) * t) * (1 + np.sin(2 * np.pi * 3 * t))
    x = x + 0.03 * rng.normal(size=len(t))
    a, b = log_mel(0.6 * x, 16000), log_mel(0.3 * x, 16000)  # 6 dB apart, neither near the top clip
    assert np.abs(a - b).mean() > 0.4  # raw Wav2Lip features move with the level (6 dB = 0.48 units)
    d = np.abs(normalise_mel(a, "clip") - normalise_mel(b, "clip"))
    # equal up to the few time-frequency cells Wav2Lip clips at its -100 dB floor (0.03 % here)
    assert np.median(d) < 1e-3 and np.quantile(d, 0.99) < 2e-2
    assert abs(float(normalise_mel(a, "clip").std()) - 1.0) < 1e-2
    assert np.array_equal(normalise_mel(a, "none"), a)
    with pytest.raises(ValueError):
        normalise_mel(a, "bogus")


def test_lag_curve_finds_a_late_prediction() -> None:
    rng = np.random.default_rng(1)
    ref = np.convolve(rng.normal(size=400), np.ones(4) / 4, mode="same")
    late = np.r_[np.zeros(2), ref[:-2]]  # pred[t + 2] = ref[t]: two frames late
    curve = lag_curve(late, ref, np.ones(400, bool))
    s = summarise([curve])
    assert s["best_lag"] == 2 and s["r_best"] == pytest.approx(1.0, abs=1e-9) and s["r_lag0"] < 0.9
    assert summarise([lag_curve(ref, ref, np.ones(400, bool))])["best_lag"] == 0
    still = summarise([lag_curve(np.ones(400), ref, np.ones(400, bool))])
    assert still["r_best"] is None and still["best_lag"] is None


def test_thirty_fps_clips_train_on_the_25_fps_grid_and_score_at_their_own_rate(
        geometry: FaceGeometry, tmp_path: Path) -> None:
    d = tmp_path / "shards"
    write_clip(d, "spkA_000", "train", n=48, seed=0, geometry=geometry, fps=30.0)
    write_clip(d, "spkB_000", "train", n=40, seed=1, geometry=geometry)
    write_clip(d, "spkC_000", "test", n=36, seed=2, geometry=geometry, fps=30.0)
    ds = ShardWindows(d, "train", DATA, fps=25.0, mel_norm="clip", lip_ids=geometry.mouth_ids)
    assert [c.num_frames for c in ds.clips] == [40, 40]  # 47/30 s on the 25 fps grid: 40 frames
    a = ds.clip_arrays(0)
    assert np.allclose(np.diff(a["timestamp_s"]), 0.04) and a["mel"].shape == (40, 16, 80)
    run = tmp_path / "run"
    train(d, run, TrainConfig(steps=30, batch_size=8, lr=2e-3, data=DATA, checkpoint_every=1000), TINY)
    m = evaluate(run / "last.pt", d, geometry)
    clip = m["per_clip"][0]
    assert clip["fps"] == 30.0 and clip["frames"] == 36 // 6 * 6 and clip["style"] == "neutral"
    assert m["model"]["lip_sync"]["best_lag"] is not None and m["mean"]["lip_sync"] is None


def test_neutral_style_and_the_checkpoint_train_mean(shard_dir: Path, trained_run: Path,
                                                     geometry: FaceGeometry, tmp_path: Path) -> None:
    ckpt = load_checkpoint(trained_run / "last.pt")
    assert style_names(ckpt) == ["spkA", "spkB", "neutral"] and ckpt.model.config.num_styles == 3
    assert resolve_style(ckpt, "neutral") == 2 and resolve_style(ckpt, "spkB") == 1
    assert resolve_style(ckpt, "0") == 0
    with pytest.raises(ShardError, match="neither an index"):
        resolve_style(ckpt, "nobody")
    e, j, n = train_mean(shard_dir)  # every usable train frame lies in a window here
    assert int(ckpt.state["train_frames"]) == n
    stored = np.asarray(ckpt.state["train_mean"])
    assert np.allclose(stored[:50], e, atol=1e-5) and np.allclose(stored[50:], j, atol=1e-6)
    offsets = np.asarray(ckpt.state["style_offsets"])
    assert offsets.shape == (3, 53) and np.allclose(offsets[2], stored)
    only_test = tmp_path / "only_test"  # a folder without a train split: scored with the stored mean
    write_clip(only_test, "spkZ_000", "test", n=30, seed=5, geometry=geometry)
    m = evaluate(trained_run / "last.pt", only_test, geometry, split="all")
    assert m["mean_baseline_source"] == "checkpoint" and m["mean_baseline_train_frames"] == n
    assert m["per_clip"][0]["style"] == "neutral" and m["clips"] == 1
    assert np.isfinite(m["model"]["LDE_mm"]) and np.isfinite(m["mean"]["LDE_mm"])
    with pytest.raises(ShardError, match="no usable train frame"):
        train_mean(only_test)


def test_data_config_keeps_all_clips_in_memory_by_default() -> None:
    assert DataConfig().cache_clips >= 32  # batches mix windows of many clips, not blocks of four


def test_validation_speakers_are_held_out_and_pick_best_pt(shard_dir: Path, geometry: FaceGeometry,
                                                          tmp_path: Path) -> None:
    import json

    config = TrainConfig(steps=40, batch_size=8, lr=2e-3, data=DATA, checkpoint_every=1000, val_speakers=1,
                         val_every=10)
    run = tmp_path / "s1"
    train(shard_dir, run, config, TINY, geometry)
    best, last = load_checkpoint(run / "best.pt"), load_checkpoint(run / "last.pt")
    held = best.state["val_speakers"]
    assert len(held) == 1 and held == last.state["val_speakers"]
    assert best.speakers == last.speakers and held[0] not in last.speakers  # not trained on
    vals = [json.loads(ln)["val_mouth_r"] for ln in (run / "metrics.jsonl").read_text().splitlines()
            if "val_mouth_r" in ln]
    assert len(vals) == 4 and float(best.state["val_mouth_r"]) == pytest.approx(max(vals))
    s2 = tmp_path / "s2"  # stage 2 from best.pt keeps the same speakers out
    train(shard_dir, s2, TrainConfig(steps=3, batch_size=4, stage=2, data=DATA, checkpoint_every=1000),
          geometry=geometry, init=run / "best.pt")
    assert load_checkpoint(s2 / "last.pt").state["val_speakers"] == held

"""evaluate: --split, the no-test-split message, both baselines and both metric readings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.errors import ShardError
from hdtf3d.shards.reader import read_shard
from hdtf3d.train.evaluate import evaluate, format_table, train_mean
from hdtf3d.train.geometry import FaceGeometry

from .conftest import write_clip

KEYS = ("LDE", "LVE", "EDE", "EVE", "LDE_mm", "LVE_mm", "EDE_mm", "EVE_mm")


def test_evaluate_test_split_model_beats_both_baselines(shard_dir: Path, trained_run: Path,
                                                        geometry: FaceGeometry) -> None:
    m = evaluate(trained_run / "last.pt", shard_dir, geometry)
    assert m["split"] == "test" and m["clips"] == 1 and m["window"] == 6 and m["windows"] == 40 // 6
    for name in ("model", "mean", "shifted"):
        assert all(np.isfinite(m[name][k]) and m[name][k] >= 0 for k in KEYS), name
        assert m[name]["windows"] == 6
    # the synthetic audio determines the targets: the overfitted model must beat audio-blind references
    for k in ("LDE", "EDE", "LDE_mm", "EDE_mm"):
        assert m["model"][k] < 0.5 * m["mean"][k] and m["model"][k] < 0.5 * m["shifted"][k], k
    assert m["mean"]["mouth_open_r"] is None  # a still mouth has no correlation
    assert m["model"]["mouth_open_r"] > 0.9
    assert "paper" in m["readings"] and "mm" in m["readings"]
    table = "\n".join(format_table(m))
    assert "paper, m" in table and "per-vertex mean, mm" in table and "shifted" in table


def test_train_mean_is_the_mean_of_usable_train_frames(shard_dir: Path) -> None:
    e, j, n = train_mean(shard_dir)
    rows_e, rows_j = [], []
    for clip in ("spkA_000", "spkA_001", "spkB_000"):  # spkB_000 has a null split: train
        s = read_shard(shard_dir / "frames" / f"{clip}.parquet")
        ok = s.array("face_found")
        rows_e.append(s.array("expression")[ok])
        rows_j.append(s.array("pose_jaw")[ok])
    assert n == 40 + 36 + 40
    assert np.allclose(e, np.concatenate(rows_e).mean(0), atol=1e-6)
    assert np.allclose(j, np.concatenate(rows_j).mean(0), atol=1e-6)


def test_split_train_and_all(shard_dir: Path, trained_run: Path, geometry: FaceGeometry) -> None:
    tr = evaluate(trained_run / "last.pt", shard_dir, geometry, split="train")
    al = evaluate(trained_run / "last.pt", shard_dir, geometry, split="all")
    assert tr["clips"] == 3 and al["clips"] == 4
    assert al["windows"] == tr["windows"] + 6


def test_no_test_split_names_the_fix(geometry: FaceGeometry, trained_run: Path, tmp_path: Path) -> None:
    for i in range(2):
        write_clip(tmp_path, f"spkA_00{i}", None, n=20, seed=i, geometry=geometry)
    with pytest.raises(ShardError, match=r"--split-test K\) or score other clips with --split train"):
        evaluate(trained_run / "last.pt", tmp_path, geometry)
    r = CliRunner().invoke(main, ["evaluate", str(trained_run / "last.pt"), str(tmp_path)])
    assert r.exit_code == 6 and "--split-test" in r.output and "--split all" in r.output
    m = evaluate(trained_run / "last.pt", tmp_path, geometry, split="all")
    assert m["clips"] == 2


def test_mouth_r_is_per_clip() -> None:
    from hdtf3d.train.evaluate import clip_mean_r

    ref = np.r_[np.arange(5.0), np.arange(5.0)]
    clip = np.r_[np.zeros(5), np.ones(5)]
    still = np.r_[np.full(5, 1.0), np.full(5, 3.0)]  # constant within each clip
    assert clip_mean_r(still, ref + 2 * clip, clip) is None  # no credit for between-clip differences
    pred = np.r_[np.arange(5.0), -np.arange(5.0)]  # clip 0: r = 1, clip 1: r = -1
    assert clip_mean_r(pred, ref, clip) == pytest.approx(0.0)
    assert clip_mean_r(pred[:5], ref[:5], clip[:5]) == pytest.approx(1.0)
    long_clip = np.r_[np.zeros(15), np.ones(5)]  # clip 0 (15 frames): r = 1; clip 1 (5 frames): r = -1
    pred, ref = np.r_[np.arange(15.0), -np.arange(5.0)], np.r_[np.arange(15.0), np.arange(5.0)]
    assert clip_mean_r(pred, ref, long_clip) == pytest.approx((15 - 5) / 20)  # weighted by frames
    assert clip_mean_r(pred, ref, long_clip, by_frames=False) == pytest.approx(0.0)  # each clip once


def test_auto_reference_takes_one_only_where_windows_are_left(shard_dir: Path, trained_run: Path,
                                                              geometry: FaceGeometry,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    from hdtf3d.train import evaluate as evaluate_module

    ckpt = trained_run / "last.pt"
    none = evaluate(ckpt, shard_dir, geometry, reference_s=0)
    auto = evaluate(ckpt, shard_dir, geometry)  # 40-frame clips (1.6 s): too short for a 2 s reference
    assert auto["reference_s"] == "auto" and auto["referenced_clips"] == 0 and "ref_mean" not in auto
    assert auto["per_clip"][0]["reference_s"] == 0.0
    assert auto["model"] == none["model"] and auto["windows"] == none["windows"]
    monkeypatch.setattr(evaluate_module, "AUTO_REFERENCE_S", 0.4)  # 10 frames: 4 windows of 6 left after
    auto = evaluate(ckpt, shard_dir, geometry)
    fixed = evaluate(ckpt, shard_dir, geometry, reference_s=0.4)
    assert auto["referenced_clips"] == 1 and auto["per_clip"][0]["reference_s"] == 0.4
    assert auto["windows"] == fixed["windows"] == 4 and auto["model"] == fixed["model"]
    assert auto["ref_mean"] == fixed["ref_mean"]


def test_auto_reference_is_off_for_a_model_of_absolute_values(trained_run: Path, shard_dir: Path,
                                                              geometry: FaceGeometry, tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    from hdtf3d.train import evaluate as evaluate_module

    state = torch.load(trained_run / "last.pt", weights_only=True)
    state["model_config"] = {**state["model_config"], "target": "absolute"}  # as --preset paper trains
    torch.save(state, tmp_path / "absolute.pt")
    monkeypatch.setattr(evaluate_module, "AUTO_REFERENCE_S", 0.4)  # long enough clips for a reference
    auto = evaluate(tmp_path / "absolute.pt", shard_dir, geometry)
    assert auto["referenced_clips"] == 0 and "ref_mean" not in auto  # no speaker mean to replace
    assert auto["model"] == evaluate(tmp_path / "absolute.pt", shard_dir, geometry, reference_s=0)["model"]
    with pytest.raises(ShardError, match="offset"):  # asked for explicitly: refused, as before
        evaluate(tmp_path / "absolute.pt", shard_dir, geometry, reference_s=0.4)


def test_articulation_is_the_detected_openings_spread() -> None:
    from hdtf3d.train.lipsync import MIN_ARTICULATION_FRAMES, articulates, articulation

    x = np.linspace(0.0, 0.1, 101)  # p10 = 0.01, p90 = 0.09
    assert articulation(x, np.ones(101, bool)) == pytest.approx(0.08)
    assert articulation(x, np.arange(101) < MIN_ARTICULATION_FRAMES - 1) is None  # too few to tell
    assert articulates(None) and articulates(0.004) and not articulates(0.0039)


def test_a_clip_whose_face_does_not_articulate_is_left_out_of_the_overall_r(
        shard_dir: Path, trained_run: Path, geometry: FaceGeometry, tmp_path: Path) -> None:
    import shutil

    from hdtf3d.train.lipsync import MIN_ARTICULATION

    d = tmp_path / "shards"
    shutil.copytree(shard_dir, d)
    write_clip(d, "spkC_000", "test", n=40, seed=7, geometry=geometry, still_mouth=True)  # a voice-over
    with_still = evaluate(trained_run / "last.pt", d, geometry)
    alone = evaluate(trained_run / "last.pt", shard_dir, geometry)
    still = next(c for c in with_still["per_clip"] if c["clip"] == "spkC_000")
    talking = next(c for c in with_still["per_clip"] if c["clip"] != "spkC_000")
    assert still["articulation"] is not None and still["articulation"] < MIN_ARTICULATION
    assert not still["lip_sync_scored"] and still["model"]["mouth_open_r"] is not None  # reported per clip
    assert talking["lip_sync_scored"] and talking["articulation"] > 10 * MIN_ARTICULATION
    assert with_still["still_mouth_clips"] == ["spkC_000"] and alone["still_mouth_clips"] == []
    for key in ("mouth_open_r", "mouth_open_r_detected", "lip_sync", "lip_sync_detected"):
        assert with_still["model"][key] == alone["model"][key], key  # the overall r: talking clips only
    assert with_still["model"]["LDE_mm"] != alone["model"]["LDE_mm"]  # its distance errors count
    assert "face does not articulate): spkC_000" in "\n".join(format_table(with_still))


def test_training_leaves_out_a_clip_whose_face_does_not_articulate(geometry: FaceGeometry,
                                                                   tmp_path: Path) -> None:
    """A voice-over clip teaches "speech -> a still mouth": train skips it and says so; evaluate and a
    plain ShardWindows keep it (scored, flagged)."""
    from hdtf3d.train.config import TrainConfig
    from hdtf3d.train.dataset import ShardWindows
    from hdtf3d.train.trainer import load_checkpoint, train

    from .conftest import DATA, TINY

    d = tmp_path / "shards"
    write_clip(d, "spkA_000", "train", n=40, seed=0, geometry=geometry)
    write_clip(d, "spkB_000", "train", n=40, seed=1, geometry=geometry, still_mouth=True)
    write_clip(d, "spkC_000", "test", n=36, seed=2, geometry=geometry)
    kept = ShardWindows(d, "train", DATA)
    assert [c.clip_id for c in kept.clips] == ["spkA_000", "spkB_000"] and kept.still_mouth_clips == []
    dropped = ShardWindows(d, "train", DATA, drop_still_mouth=True)
    assert [c.clip_id for c in dropped.clips] == ["spkA_000"] and dropped.still_mouth_clips == ["spkB_000"]
    result = train(d, tmp_path / "run", TrainConfig(steps=5, batch_size=4, lr=1e-3, data=DATA,
                                                    checkpoint_every=1000), TINY)
    assert result.skipped_still_mouth == ["spkB_000"]
    ckpt = load_checkpoint(result.checkpoint)
    assert ckpt.speakers == ["spkA"] and ckpt.state["still_mouth_clips"] == ["spkB_000"]  # no style for spkB
    write_clip(d, "spkA_009", "train", n=40, seed=9, geometry=geometry, still_mouth=True)  # the data changed
    more = TrainConfig(steps=8, batch_size=4, lr=1e-3, data=DATA, checkpoint_every=1000)
    with pytest.raises(ShardError, match="clips left out as not articulating differ"):
        train(d, tmp_path / "run", more, TINY, resume=True)
    with pytest.raises(ShardError, match=r"usable frames in a row \(1 left out: their face does not"):
        ShardWindows(d, "train", DATA, drop_still_mouth=True,
                     speaker_filter=(True, frozenset({"spkB"})))

"""Training: overfitting a tiny synthetic set, exact resume, stage-2 mouth closure, evaluation."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from torch.utils.data import default_collate

from hdtf3d.cli import main
from hdtf3d.errors import ShardError
from hdtf3d.train.config import ModelConfig, TrainConfig
from hdtf3d.train.dataset import ShardWindows
from hdtf3d.train.geometry import FaceGeometry, project
from hdtf3d.train.losses import (
    face_box_coordinates,
    mouth_closure_loss,
    predicted_lips_px,
    regression_loss,
)
from hdtf3d.train.trainer import load_checkpoint, train

from .conftest import DATA, TINY, write_clip


def _losses(log: Path) -> list[float]:
    return [json.loads(line)["loss"] for line in log.read_text().splitlines()]


def test_overfits_tiny_set(trained_run: Path) -> None:
    losses = _losses(trained_run / "metrics.jsonl")
    assert len(losses) == 250
    first, last = np.mean(losses[:5]), np.mean(losses[-5:])
    assert first / last >= 10.0, (first, last)
    ckpt = load_checkpoint(trained_run / "last.pt")
    assert ckpt.state["step"] == 250 and ckpt.speakers == ["spkA", "spkB"]


def test_resume_equals_uninterrupted(shard_dir: Path, tmp_path: Path) -> None:
    model = ModelConfig(**{**TINY.__dict__, "dropout": 0.2})  # dropout exercises the saved RNG state
    config = TrainConfig(steps=6, batch_size=4, lr=1e-3, seed=3, data=DATA, checkpoint_every=3)
    train(shard_dir, tmp_path / "a", config, model)
    half = TrainConfig(**{**config.__dict__, "steps": 3})
    train(shard_dir, tmp_path / "b", half, model)
    train(shard_dir, tmp_path / "b", config, resume=True)
    a, b = load_checkpoint(tmp_path / "a" / "last.pt"), load_checkpoint(tmp_path / "b" / "last.pt")
    for key, value in a.model.state_dict().items():
        assert torch.equal(value, b.model.state_dict()[key]), key
    assert _losses(tmp_path / "a" / "metrics.jsonl") == _losses(tmp_path / "b" / "metrics.jsonl")


def test_existing_run_needs_resume_and_a_cut_log_line_is_tolerated(shard_dir: Path, tmp_path: Path) -> None:
    config = TrainConfig(steps=2, batch_size=4, lr=1e-3, data=DATA, checkpoint_every=1)
    train(shard_dir, tmp_path, config, TINY)
    before = (tmp_path / "last.pt").read_bytes()
    with pytest.raises(ShardError, match="pass --resume"):
        train(shard_dir, tmp_path, config, TINY)
    assert (tmp_path / "last.pt").read_bytes() == before
    with open(tmp_path / "metrics.jsonl", "a") as log:
        log.write('{"step": 3, "lo')  # a line cut short by kill -9
    longer = TrainConfig(**{**config.__dict__, "steps": 3})
    train(shard_dir, tmp_path, longer, resume=True)
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines] == [1, 2, 3]


def test_project_hand_values() -> None:
    pts = torch.tensor([[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]]])
    px = project(pts, torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([500.0]),
                 torch.tensor([[100.0, 80.0]]))
    # model y is up, image v is down: +y moves the point up in the image
    expected = torch.tensor([[[100.0, 80.0], [150.0, 80.0], [100.0, 30.0]]])
    assert torch.allclose(px, expected, atol=1e-4)


def test_mouth_closure_zero_at_ground_truth(shard_dir: Path, geometry: FaceGeometry) -> None:
    ds = ShardWindows(shard_dir, "train", DATA, lip_ids=geometry.mouth_ids)
    batch = default_collate([ds[i] for i in range(0, len(ds), 7)])
    b, t = batch["pose_jaw"].shape[:2]
    px = predicted_lips_px(geometry, batch, batch["expression"], batch["pose_jaw"])
    gt, box = batch["lips_px"].reshape(b * t, -1, 2), batch["face_box"].reshape(b * t, 4)
    assert gt.shape[1] == px.shape[1] == len(geometry.mouth_ids) == 40  # outer + inner, both lips
    mask = batch["lip_mask"].reshape(-1)
    assert bool(mask.all())
    assert float(mouth_closure_loss(px, gt, box, mask)) < 1e-3  # projections agree to < 0.01 px
    zero = regression_loss(batch["expression"], batch["pose_jaw"], batch["expression"], batch["pose_jaw"])
    assert float(zero) < 1e-5


def test_mouth_closure_normalisation_is_the_face_box() -> None:
    """Pins eq. 10's units: (p - box centre) / (max(box w, h) / 2), summed |dx| + |dy| over K points."""
    gt = torch.tensor([[[120.0, 70.0], [140.0, 75.0], [130.0, 80.0]]])  # K = 3 lip points
    box = torch.tensor([[100.0, 50.0, 160.0, 90.0]])  # 60 x 40 px: side 60, half-side 30
    mask = torch.tensor([True])
    loss = mouth_closure_loss(gt + torch.tensor([3.0, 0.0]), gt, box, mask)
    assert float(loss) == pytest.approx(3 * 3.0 / 30.0, rel=1e-6)  # 0.1 per point
    loss = mouth_closure_loss(gt + torch.tensor([1.5, -1.5]), gt, box, mask)
    assert float(loss) == pytest.approx(3 * 3.0 / 30.0, rel=1e-6)
    # the same face at twice the resolution (points and box scaled): the same loss
    assert float(mouth_closure_loss(2 * gt + torch.tensor([6.0, 0.0]), 2 * gt, 2 * box, mask)) == \
        pytest.approx(0.3, rel=1e-6)
    # the centre maps to 0 and the box's wider edge to +-1
    unit = face_box_coordinates(torch.tensor([[[130.0, 70.0], [160.0, 70.0]]]), box)
    assert torch.allclose(unit, torch.tensor([[[0.0, 0.0], [1.0, 0.0]]]))
    # a masked-out frame (NaN landmarks, no box) does not count
    nan = torch.full((1, 3, 2), float("nan"))
    two = mouth_closure_loss(torch.cat([gt + torch.tensor([3.0, 0.0]), gt]), torch.cat([gt, nan]),
                             torch.cat([box, torch.full((1, 4), float("nan"))]), torch.tensor([True, False]))
    assert float(two) == pytest.approx(0.3, rel=1e-6)


def test_stage2_trains_with_mouth_closure(shard_dir: Path, trained_run: Path, geometry: FaceGeometry,
                                          tmp_path: Path) -> None:
    config = TrainConfig(steps=3, batch_size=4, lr=1e-4, stage=2, data=DATA)
    result = train(shard_dir, tmp_path, config, geometry=geometry, init=trained_run / "last.pt")
    assert set(result.losses) == {"loss", "reg", "mc"} and np.isfinite(result.losses["mc"])
    assert result.losses["loss"] == pytest.approx(result.losses["reg"] + 0.1 * result.losses["mc"], rel=1e-5)


def test_cli_train_json(shard_dir: Path, tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["train", str(shard_dir), "--out", str(tmp_path), "--steps", "2",
                                  "--batch-size", "2", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["step"] == 2
    r = CliRunner().invoke(main, ["train", str(shard_dir), "--out", str(tmp_path / "x"), "--resume"])
    assert r.exit_code == 6 and "no checkpoint" in r.output


def test_paper_preset_sizes() -> None:
    from hdtf3d.train.config import PRESET_BATCH, preset_model

    paper = preset_model("paper")
    assert paper.audio_dim == 512 and paper.window == 12 and paper.mel_frames == 16 and paper.mel_bins == 80
    assert PRESET_BATCH["paper"] == {1: 128, 2: 16}  # paper §4.1
    assert preset_model("cpu") == ModelConfig() and TrainConfig().lr == 1e-4
    assert TrainConfig().loss.mc_weight == 0.1


def test_learning_rate_schedules_known_values() -> None:
    from hdtf3d.train.trainer import step_lr

    constant = TrainConfig(steps=100, lr=1e-3)
    assert [step_lr(constant, s) for s in (0, 50, 99)] == [1e-3] * 3
    cosine = TrainConfig(steps=100, lr=1e-3, lr_schedule="cosine")
    assert step_lr(cosine, 0) == pytest.approx(1e-3, rel=1e-12)
    assert step_lr(cosine, 50) == pytest.approx(5e-4, rel=1e-12)  # half way: half the rate
    assert step_lr(cosine, 99) == pytest.approx(1e-3 * 0.5 * (1 + np.cos(np.pi * 0.99)), rel=1e-12)
    rates = [step_lr(cosine, s) for s in range(100)]
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False)) and rates[-1] < 1e-6
    with pytest.raises(ValueError):
        step_lr(TrainConfig(lr_schedule="step"), 0)


def test_resume_refuses_another_rate_schedule_or_data_config(shard_dir: Path, tmp_path: Path) -> None:
    from dataclasses import replace

    from hdtf3d.train.config import DataConfig

    config = TrainConfig(steps=4, batch_size=4, lr=1e-3, seed=1, data=DATA, checkpoint_every=2,
                         lr_schedule="cosine")
    train(shard_dir, tmp_path / "run", replace(config, steps=2), TINY)
    cases = {"--steps (2": config,  # a cosine schedule spans the run's own steps
             "--lr (0.001)": replace(config, steps=2, lr=3e-4),
             "--lr-schedule (cosine)": replace(config, steps=2, lr_schedule="constant"),
             "--speeds (1)": replace(config, steps=2, data=DataConfig(window=6, stride=2, speeds=(1.0, 1.1))),
             "--freq-mask (0)": replace(config, steps=2, data=DataConfig(window=6, stride=2, freq_mask=8))}
    for message, changed in cases.items():
        with pytest.raises(ShardError, match=re.escape(message)):
            train(shard_dir, tmp_path / "run", changed, resume=True)
    train(shard_dir, tmp_path / "run", replace(config, steps=2), resume=True)  # the run's own: fine


def test_split_all_trains_on_the_test_clips_too(geometry: FaceGeometry, tmp_path: Path) -> None:
    """``train --split all`` (make proof's release model): every clip, the test speaker's too, is
    trained on and its speaker gets a style; --resume refuses the other split; --val-speakers cannot go
    with it."""
    from dataclasses import replace

    shards = tmp_path / "shards"
    shards.mkdir()
    clips = {"spkA_000": "train", "spkB_000": "train", "spkC_000": "test"}
    for seed, (clip_id, split) in enumerate(clips.items()):
        write_clip(shards, clip_id, split, n=40, seed=seed, geometry=geometry)
    config = TrainConfig(steps=2, batch_size=4, lr=1e-3, data=DATA, checkpoint_every=2)
    only_train = train(shards, tmp_path / "train", config, TINY)
    every = train(shards, tmp_path / "all", replace(config, split="all"), TINY)
    assert load_checkpoint(only_train.checkpoint).speakers == ["spkA", "spkB"]
    assert load_checkpoint(every.checkpoint).speakers == ["spkA", "spkB", "spkC"]  # the test speaker's style
    with pytest.raises(ShardError, match=re.escape("--split (all)")):
        train(shards, tmp_path / "all", replace(config, steps=4), resume=True)
    r = CliRunner().invoke(main, ["train", str(shards), "--out", str(tmp_path / "v"), "--split", "all",
                                  "--val-speakers", "1"])
    assert r.exit_code == 2 and "--val-speakers needs --split train" in r.output


def test_a_split_all_model_never_scores_a_test_split_or_starts_a_train_split_run(
    geometry: FaceGeometry, shard_dir: Path, tmp_path: Path
) -> None:
    """Its own folder's test clips were trained on: evaluate refuses their split (other folders: --split
    all); --init across splits and TrainConfig(split="all", val_speakers=...) are refused."""
    from dataclasses import replace

    from hdtf3d.train.evaluate import evaluate

    config = TrainConfig(steps=2, batch_size=4, lr=1e-3, data=DATA, checkpoint_every=2)
    every = train(shard_dir, tmp_path / "all", replace(config, split="all"), TINY)
    with pytest.raises(ShardError, match="cannot score a test split"):
        evaluate(every.checkpoint, shard_dir, geometry, split="test")
    assert evaluate(every.checkpoint, shard_dir, geometry, split="all")["clips"] > 0
    with pytest.raises(ShardError, match="was trained with --split all"):
        train(shard_dir, tmp_path / "s2", config, init=every.checkpoint)
    only_train = train(shard_dir, tmp_path / "train", config, TINY)
    with pytest.raises(ShardError, match="was trained with --split train"):
        train(shard_dir, tmp_path / "s2b", replace(config, split="all"), init=only_train.checkpoint)
    with pytest.raises(ValueError, match="none is left to hold out"):
        TrainConfig(split="all", val_speakers=1)
    with pytest.raises(ValueError, match="split must be"):
        TrainConfig(split="test")

"""The default trainer fits its own data: one speaker of the corpus, real tracked frames, mouth r >= 0.8.

Tracks the first 12 s (300 frames, landmarks only) of ``corpus/edtalk_pose_source2.mp4`` (the issue's
60 s single-speaker clip; the first fifth keeps the test to about a minute on two cores), trains the
default (cpu) preset for 200 stage-1 steps and scores the training frames. Measured when written:
mouth-opening r 0.91 after 160 steps, 0.97 after 400 (the old trainer: r ~ 0.1 on its training
speakers). Skips when ../shared/media/corpus is absent.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.train.config import ModelConfig, TrainConfig
from hdtf3d.train.evaluate import evaluate
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.trainer import train


@pytest.mark.slow
def test_default_trainer_overfits_one_real_speaker(tmp_path: Path, geometry: FaceGeometry) -> None:
    from tests.conftest import shared_media

    video = shared_media("corpus/edtalk_pose_source2.mp4")
    shards = tmp_path / "shards"
    r = CliRunner().invoke(main, ["track", str(video), "-o", str(shards), "--start", "0", "--end", "12",
                                  "--encoders", "off", "--split", "train", "--no-progress", "--json"])
    assert r.exit_code == 0, r.output
    torch.set_num_threads(1)
    config = TrainConfig(steps=200, batch_size=16, lr=1e-3, style_dropout=0.0, checkpoint_every=1000)
    train(shards, tmp_path / "run", config, ModelConfig())
    m = evaluate(tmp_path / "run" / "last.pt", shards, geometry, split="train", reference_s=0)  # all frames
    assert m["clips"] == 1 and m["frames"] >= 288
    assert m["model"]["mouth_open_r"] >= 0.8, json.dumps(m["model"])
    assert m["model"]["LDE_mm"] < m["mean"]["LDE_mm"] and m["model"]["LVE_mm"] < m["mean"]["LVE_mm"]
    assert abs(m["model"]["lip_sync"]["best_lag"]) <= 1

"""Landmarks-only (``--encoders off``) shards through train -> evaluate: the clip beta comes from the
metadata ``identity.shape`` (the per-frame ``shape`` column is null), albedo/light are not measured."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from hdtf3d.shards.reader import read_shard
from hdtf3d.train.config import TrainConfig
from hdtf3d.train.dataset import ShardWindows
from hdtf3d.train.evaluate import evaluate
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.trainer import train

from .conftest import DATA, LANDMARK_BETA, TINY, write_clip


def test_encoders_off_shards_train_and_evaluate(tmp_path: Path, geometry: FaceGeometry) -> None:
    shards = tmp_path / "shards"
    for seed, (clip_id, split) in enumerate({"spkA_000": "train", "spkB_000": "test"}.items()):
        write_clip(shards, clip_id, split, n=24, seed=seed, geometry=geometry, encoders=False)
    assert np.isnan(read_shard(shards / "frames" / "spkA_000.parquet").array("shape")).all()

    window = ShardWindows(shards, "train", DATA, lip_ids=geometry.mouth_ids)[0]
    np.testing.assert_array_equal(window["shape"].numpy(), LANDMARK_BETA)  # clip beta, not the null column
    assert torch.isnan(window["albedo"]).all() and torch.isfinite(window["pose_neck"]).all()

    torch.set_num_threads(1)
    config = TrainConfig(steps=10, batch_size=4, data=DATA, checkpoint_every=100)
    train(shards, tmp_path / "run", config, TINY)
    m = evaluate(tmp_path / "run" / "last.pt", shards, geometry)
    assert m["clips"] == 1 and m["windows"] == 24 // DATA.window
    # the ground-truth meshes are posed with the clip beta (the null shape column would make them all NaN)
    assert all(np.isfinite(m[name][k]) for name in ("model", "mean") for k in ("LVE", "LVE_mm", "EVE"))

"""The trainer end to end on real tracked frames (the committed demo clip), tiny and fast.

Tracks two intervals of demo/hdtf_RD_Radio34_000.mp4 (train 0-2 s, test 2-3.5 s), trains the tiny network
(stage 1, then stage 2 with the mouth-closure loss), evaluates against both baselines, animates with
the demo video as --reference (tracked on the fly) and renders the result. It proves the plumbing on
real data, not that the model learns (that is the README's real-data table).
"""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.shards.layout import shard_paths
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_shard
from hdtf3d.train.config import DataConfig, TrainConfig
from hdtf3d.train.trainer import train

from .conftest import TINY


def _run(args: list[str]) -> dict:
    r = CliRunner().invoke(main, [*args, "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.output[r.output.index("{"):])


@pytest.fixture(scope="module")
def real_shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.conftest import DEMO_CLIP

    out = tmp_path_factory.mktemp("real")
    for clip, start, end, split in (("hdtf_RD_Radio34_000", 0, 2, "train"),
                                    ("hdtf_RD_Radio34_001", 2, 3.5, "test")):
        _run(["track", str(DEMO_CLIP), "-o", str(out), "--clip-id", clip, "--start", str(start), "--end",
              str(end), "--split", split, "--no-progress"])
    return out


def test_tiny_training_on_real_tracked_frames(real_shards: Path, tmp_path: Path) -> None:
    from tests.conftest import DEMO_CLIP

    torch.set_num_threads(1)
    s1 = tmp_path / "s1"
    config = TrainConfig(steps=40, batch_size=8, lr=2e-3, data=DataConfig(window=12, stride=2),
                         checkpoint_every=1000)
    train(real_shards, s1, config, TINY)
    losses = [json.loads(line)["loss"] for line in (s1 / "metrics.jsonl").read_text().splitlines()]
    assert np.mean(losses[-5:]) < np.mean(losses[:5])
    s2 = _run(["train", str(real_shards), "--out", str(tmp_path / "s2"), "--stage", "2", "--init",
               str(s1 / "last.pt"), "--steps", "3", "--batch-size", "4"])
    assert np.isfinite(s2["mc"]) and s2["mc"] > 0
    m = _run(["evaluate", str(tmp_path / "s2" / "last.pt"), str(real_shards)])
    assert m["clips"] == 1 and m["windows"] == 37 // 12
    for name in ("model", "mean", "shifted"):
        assert all(np.isfinite(m[name][k]) for k in ("LDE", "EDE", "LDE_mm", "EVE_mm")), name
    anim = tmp_path / "anim" / "talk.parquet"
    test_wav, test_shard = shard_paths(real_shards, "hdtf_RD_Radio34_001")[::-1]
    _run(["animate", str(test_wav), "--checkpoint", str(s1 / "last.pt"),
          "--reference", str(DEMO_CLIP), "--reference-seconds", "0.5", "--camera-from",
          str(test_shard), "-o", str(anim)])
    assert validate_shard(anim) == []
    shard = read_shard(anim)
    src_cam = read_shard(test_shard).array("cam_rotation")
    assert np.allclose(shard.array("cam_rotation"), src_cam, atol=1e-5)  # same fps: frame for frame
    assert shard.metadata["source"]["reference"] == str(DEMO_CLIP)
    image = tmp_path / "face.png"  # a still image as the reference: a one-frame track
    with av.open(str(DEMO_CLIP)) as c:
        next(c.decode(video=0)).to_image().save(image)
    still = _run(["animate", str(test_wav), "--checkpoint", str(s1 / "last.pt"), "--reference",
                  str(image), "--camera-from", str(test_shard), "-o", str(tmp_path / "s.parquet")])
    assert still["frames"] == shard.num_frames
    video = tmp_path / "anim.mp4"
    _run(["render", str(anim), "-o", str(video)])
    with av.open(str(video)) as c:
        assert c.streams.video[0].frames == shard.num_frames and len(c.streams.audio) == 1

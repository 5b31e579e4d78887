"""Windows, styles, identity and the deterministic data order of ShardWindows."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hdtf3d.shards.manifest import speaker_of
from hdtf3d.train.config import DataConfig
from hdtf3d.train.dataset import ShardWindows, epoch_order, step_indices, window_starts


def test_speaker_of() -> None:
    assert speaker_of("hdtf_RD_Radio34_000") == "hdtf_RD_Radio34"
    assert speaker_of("WDA_BarackObama1_000") == "WDA_BarackObama"
    assert speaker_of("plainname") == "plainname"


def test_window_starts_skip_unusable() -> None:
    usable = np.ones(20, bool)
    usable[9] = False
    assert window_starts(usable, 4, 1).tolist() == [0, 1, 2, 3, 4, 5, 10, 11, 12, 13, 14, 15, 16]
    assert window_starts(usable, 4, 4).tolist() == [0, 4, 12, 16]
    assert window_starts(np.ones(3, bool), 4, 1).tolist() == []


def test_dataset_items(shard_dir: Path) -> None:
    ds = ShardWindows(shard_dir, "train", DataConfig(window=12, stride=1))
    assert ds.speakers == ["spkA", "spkB"]  # the null-split clip spkB_000 counts as train
    assert [c.clip_id for c in ds.clips] == ["spkA_000", "spkA_001", "spkB_000"]
    # 40 frames -> 29 windows; spkA_001 has 4 unusable frames at the end -> 25
    assert [len(c.starts) for c in ds.clips] == [29, 25, 29] and len(ds) == 83
    item = ds[len(ds) - 1]
    assert item["mel"].shape == (12, 16, 80) and item["expression"].shape == (12, 50)
    assert item["pose_jaw"].shape == (12, 3) and item["lips_px"].shape[0] == 12
    assert item["shape"].shape == (100,) and item["light_sh"].shape == (27,)
    assert int(item["style"]) == 1
    assert all(np.isfinite(v.numpy()).all() for v in item.values())


def test_data_order_is_deterministic_and_covers_epoch(shard_dir: Path) -> None:
    ds = ShardWindows(shard_dir, "train", DataConfig(window=12, stride=4, cache_clips=2))
    order = epoch_order(ds, 0, 0)
    assert sorted(order.tolist()) == list(range(len(ds)))
    assert not np.array_equal(order, epoch_order(ds, 0, 1))
    a = step_indices(ds, seed=0, step=5, batch_size=7)
    assert np.array_equal(a, step_indices(ds, seed=0, step=5, batch_size=7))
    flat = np.concatenate([order, epoch_order(ds, 0, 1)])
    assert np.array_equal(a, flat[35:42])


def test_speaker_balance_gives_every_speaker_the_same_share(shard_dir: Path) -> None:
    ds = ShardWindows(shard_dir, "train", DataConfig(window=12, stride=1, balance="speaker"))
    assert [len(c.starts) for c in ds.clips] == [29, 25, 29]  # spkA: 2 clips, 54 windows; spkB: 1, 29
    speaker_of_window = np.repeat([c.speaker for c in ds.clips], [len(c.starts) for c in ds.clips])
    for epoch in (0, 1):
        order = epoch_order(ds, 0, epoch)
        assert len(order) == 2 * (len(ds) // 2)  # W // S draws per speaker
        names, counts = np.unique(speaker_of_window[order], return_counts=True)
        assert names.tolist() == ["spkA", "spkB"] and counts.tolist() == [41, 41]
        assert set(order.tolist()) <= set(range(len(ds)))
    assert np.array_equal(epoch_order(ds, 3, 0), epoch_order(ds, 3, 0))
    flat = np.concatenate([epoch_order(ds, 0, 0), epoch_order(ds, 0, 1)])
    assert np.array_equal(step_indices(ds, seed=0, step=11, batch_size=8), flat[88:96])  # across epochs
    plain = ShardWindows(shard_dir, "train", DataConfig(window=12, stride=1))
    assert sorted(epoch_order(plain, 0, 0).tolist()) == list(range(len(plain)))  # the default: each once


def test_all_lip_ids_are_mediapipe_lips_outer_and_inner() -> None:
    from hdtf3d.train.geometry import all_lip_ids, inner_lip_ids

    ids = all_lip_ids()
    assert len(ids) == 40 and len(set(ids.tolist())) == 40
    assert set(inner_lip_ids().tolist()) < set(ids.tolist())
    # FACEMESH_LIPS (mediapipe/python/solutions/face_mesh_connections.py): its 40 distinct vertices
    facemesh_lips = {61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 185, 40, 39, 37, 0, 267, 269, 270,
                     409, 78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 191, 80, 81, 82, 13, 312, 311,
                     310, 415}
    assert set(ids.tolist()) == facemesh_lips

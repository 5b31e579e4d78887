"""A dataset run decides the encoders' precision once (issue 22): its parent resolves it, hashes with it
and hands the same plan to every clip, so the run's config hash and every shard's agree by construction,
not through the parity cache. The real tracker, in this process (the inline backend)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdtf3d.shards.reader import read_shard
from tests.video_files import decoded_frames, encode_rgb_frames

DEMO = Path(__file__).resolve().parents[2] / "demo" / "hdtf_RD_Radio34_000.mp4"


def test_the_parent_decides_the_precision_once_for_every_clip(tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import pipelines.track as track_mod
    from hdtf3d.assets.registry import resolve_assets
    from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset

    videos = tmp_path / "videos"
    videos.mkdir()
    frames = decoded_frames(DEMO, 0, 2)
    for k, frame in enumerate(frames):
        encode_rgb_frames(videos / f"spk_00{k}.mp4", [frame])
    calls: list[str] = []
    real = track_mod.encoder_plan

    def counted(config, assets):  # type: ignore[no-untyped-def]
        calls.append("plan")
        return real(config, assets)

    monkeypatch.setattr(track_mod, "encoder_plan", counted)
    config = track_mod.TrackConfig(encoders=True)  # --encoders on: the demo encoders, precision auto
    out = tmp_path / "out"
    plan = plan_dataset([videos])
    summary = run_dataset(plan, choose_split(plan, None, None, 0, out), out, config, resolve_assets(),
                          RunOptions(workers=1, backend="inline", progress=False))  # fmt: skip
    assert summary["clips"]["ok"] == 2, summary
    assert calls == ["plan"]  # the parent's, for the hash and both clips
    for clip in ("spk_000", "spk_001"):
        meta = read_shard(out / "frames" / f"{clip}.parquet").metadata
        assert meta["config_hash"] == summary["config_hash"]
        assert meta["encoder_runtime"]["requested"] == "auto"

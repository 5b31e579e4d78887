"""`hdtf3d dataset` on a video with a cut (the committed demo clip, then the same speaker from a closer
camera): one job publishes two clips, ``cut_s0`` / ``cut_s1``; the folder validates, is byte-identical with
1 and 2 workers, a rerun skips the job, and clips a job published before (one clip, tracked with splitting
off) and not now leave folder and manifest."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.assets.registry import resolve_assets
from hdtf3d.cli import main
from hdtf3d.media.audio import load_audio
from hdtf3d.quality.segments import SegmentConfig
from hdtf3d.shards.manifest import load_manifest
from hdtf3d.shards.validate import validate_dir
from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset
from pipelines.track import TrackConfig, used_assets
from tests.conftest import DEMO_CLIP
from tests.pipelines.fake_runs import folder_files
from tests.video_files import decoded_frames, encode_av

pytestmark = pytest.mark.slow
FPS, RATE, HALF = 25, 16000, 30


def _videos(root: Path) -> Path:
    """cut.mkv: 30 demo frames, then 30 later ones from a 70 % centre crop (a closer camera), with the
    demo's audio; plain.mkv: 30 other demo frames."""
    import cv2

    audio = load_audio(DEMO_CLIP, 0.0, 8.0)
    assert audio is not None
    wav = audio.samples

    def sound(start: int) -> np.ndarray:
        return wav[start * RATE // FPS : (start + HALF) * RATE // FPS]

    a, b = decoded_frames(DEMO_CLIP, 0, HALF), decoded_frames(DEMO_CLIP, 100, HALF)
    zoom = [cv2.resize(f[77:435, 77:435], (512, 512), interpolation=cv2.INTER_AREA) for f in b]
    root.mkdir(parents=True)
    encode_av(root / "cut.mkv", a + zoom, np.concatenate([sound(0), sound(100)]))
    encode_av(root / "plain.mkv", decoded_frames(DEMO_CLIP, 150, HALF), sound(150))
    return root


def _dataset(videos: Path, out: Path, *args: str) -> dict:
    res = CliRunner().invoke(main, ["dataset", str(videos), "-o", str(out), "--json", *args])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout[res.stdout.find("{"):])


def test_one_job_two_shot_clips_deterministic_and_resumed(tmp_path: Path) -> None:
    videos = _videos(tmp_path / "videos")
    out1, out2 = tmp_path / "w2", tmp_path / "w1"
    summary = _dataset(videos, out1, "--workers", "2")
    assert summary["clips"]["ok"] == 2 and summary["frames"] == 3 * HALF
    clips = load_manifest(out1)["clips"]
    assert sorted(clips) == ["cut_s0", "cut_s1", "plain"]
    assert clips["cut_s1"]["shot"] == {"of": "cut", "index": 1, "clips": ["cut_s0", "cut_s1"]}
    assert clips["cut_s0"]["rows"] + clips["cut_s1"]["rows"] == 2 * HALF
    assert abs(clips["cut_s0"]["rows"] - HALF) <= 1
    assert clips["cut_s0"]["speaker"] == clips["cut_s1"]["speaker"]
    assert validate_dir(out1).problems == []
    _dataset(videos, out2, "--workers", "1")
    assert folder_files(out1) == folder_files(out2)
    again = _dataset(videos, out1, "--workers", "2")
    assert again["clips"] == {"total": 2, "ok": 0, "failed": 0, "skipped": 2}
    assert folder_files(out1) == folder_files(out2)


def test_clips_of_an_earlier_split_are_replaced(tmp_path: Path) -> None:
    videos = _videos(tmp_path / "videos")
    (videos / "plain.mkv").unlink()
    out = tmp_path / "out"
    config = TrackConfig(encoders=False, segments=SegmentConfig(enabled=False))
    plan = plan_dataset([videos])
    assets = used_assets(config, resolve_assets(None))
    run_dataset(plan, choose_split(plan, None, None, 0), out, config, assets, RunOptions(progress=False))
    assert sorted(load_manifest(out)["clips"]) == ["cut"]
    _dataset(videos, out, "--workers", "1")  # splitting on (the default): another config, tracked again
    assert sorted(load_manifest(out)["clips"]) == ["cut_s0", "cut_s1"]
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["cut_s0.parquet", "cut_s1.parquet"]
    assert sorted(p.name for p in (out / "audio").iterdir()) == ["cut_s0.wav", "cut_s1.wav"]
    assert validate_dir(out).problems == []

"""End to end with the real tracker: `hdtf3d dataset` on good, broken and faceless clips, and on HDTF
annotations (intervals of the committed demo clip). Clips are kept to ~1 s: the demo encoders are full
ResNet-50s (tens of ms per frame on 2 cores).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.errors import AssetError
from hdtf3d.shards.manifest import load_manifest
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_dir
from tests.video_files import decoded_frames, encode_rgb_frames


@pytest.fixture(autouse=True)
def _need_demo_encoders() -> None:
    from hdtf3d.assets.registry import resolve_assets

    try:
        assets = resolve_assets()
        missing = [a for a in ("encoder_coarse", "encoder_expression") if not assets.path(a).is_file()]
    except AssetError as err:
        missing = [str(err)]
    if missing:
        build = ".venv/bin/hdtf3d assets build-demo --encoders-only"
        pytest.skip(f"demo encoders not built ({missing}): run {build}")


def _invoke(args: list[str]) -> tuple[int, dict]:
    from hdtf3d.cli import main

    res = CliRunner().invoke(main, ["dataset", *args, "--json"])
    start = res.stdout.find("{")
    return res.exit_code, (json.loads(res.stdout[start:]) if start >= 0 else {"output": res.output})


def test_mixed_folder_real_tracker(tmp_path: Path, demo_clip: Path) -> None:
    videos = tmp_path / "videos"
    (videos / "sub").mkdir(parents=True)
    encode_rgb_frames(videos / "good_a.mp4", decoded_frames(demo_clip, 0, 20))
    encode_rgb_frames(videos / "sub" / "good_b.mp4", decoded_frames(demo_clip, 100, 15))
    rng = np.random.default_rng(0)
    noise = [rng.integers(0, 256, (128, 128, 3), dtype=np.uint8) for _ in range(8)]
    encode_rgb_frames(videos / "noise.mp4", noise)
    data = bytearray(demo_clip.read_bytes())
    data[:4096] = rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    (videos / "corrupt.mp4").write_bytes(bytes(data))
    (videos / "empty.mp4").write_bytes(b"")
    (videos / "text.mp4").write_text("this is not a video\n")
    out = tmp_path / "shards"

    code, summary = _invoke([str(videos), "-o", str(out), "--workers", "2"])
    assert code == 1, summary
    assert summary["clips"] == {"total": 6, "ok": 2, "failed": 4, "skipped": 0}
    assert summary["frames"] == 35
    stages = {r["clip"]: r["stage"] for r in summary["failures"]}
    assert stages == {"corrupt": "decode", "empty": "decode", "text": "decode", "noise": "perception"}
    ledger = [json.loads(x) for x in (out / "_failures.jsonl").read_text().splitlines()]
    assert [r["clip"] for r in ledger] == ["corrupt", "empty", "noise", "text"]
    assert sorted(p.name for p in out.glob("frames/*.parquet")) == ["good_a.parquet", "good_b.parquet"]
    report = validate_dir(out)
    assert report.ok, report.to_json()

    code, again = _invoke([str(videos), "-o", str(out), "--workers", "2"])
    assert code == 1 and again["clips"]["skipped"] == 2 and again["clips"]["ok"] == 0


def test_hdtf_annotations_real_tracker(tmp_path: Path, demo_clip: Path) -> None:
    ann = tmp_path / "HDTF_dataset"
    ann.mkdir()
    times = "\ufeffRadio34.mp4 00:00-00:01 00:04-00:05 \r\nRadio99.mp4 00:01-00:02\r\n"
    (ann / "RD_annotion_time.txt").write_bytes(times.encode())
    (ann / "RD_crop_wh.txt").write_text("Radio34_0.mp4 10 400 0 400\nRadio34_1.mp4 bad\n")
    videos = tmp_path / "videos"
    videos.mkdir()
    (videos / "RD_Radio34.mp4").symlink_to(demo_clip)
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["RD_Radio34_0"], "test": ["RD_Radio34_1"]}))
    out = tmp_path / "shards"
    code, summary = _invoke([str(videos), "-o", str(out), "--hdtf-annotations", str(ann),
                             "--split-file", str(split)])
    assert code == 0, summary
    assert summary["clips"]["ok"] == 2 and summary["missing_videos"] == ["RD_Radio99"]
    assert any("RD_crop_wh.txt:2" in p for p in summary["annotation_problems"])
    manifest = load_manifest(out)
    assert {c: e["split"] for c, e in manifest["clips"].items()} == {"RD_Radio34_0": "train",
                                                                     "RD_Radio34_1": "test"}
    assert manifest["split"]["method"] == "file"
    shard = read_shard(out / "frames" / "RD_Radio34_0.parquet")
    assert shard.num_frames == 25
    assert shard.metadata["source"]["hdtf"]["crop_wh"] == [10, 400, 0, 400]
    assert validate_dir(out).ok

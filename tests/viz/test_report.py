"""`hdtf3d report` on a v2 dataset folder: failures, overview, shading runs, worst-frame sheets."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.writer import ShardWriter
from hdtf3d.viz.report_plots import runs
from hdtf3d.viz.report_sheet import worst_frames
from tests.badinput import media as m

W, H, N, FPS = 160, 120, 12, 25


def _video(path: Path) -> Path:
    frames = [np.full((H, W, 3), 10 * k, np.uint8) for k in range(N)]
    return m.write_clip(path, frames, fps=FPS, codec="mpeg4")


def _shard(layout: ShardLayout, clip_id: str, video: Path) -> np.ndarray:
    cols = empty_columns(N)
    cols["clip_id"] = [clip_id] * N
    cols["timestamp_s"] = np.arange(N) / FPS
    cols["face_found"][:] = cols["fit_ok"][:] = True
    cols["image_size"][:] = (W, H)
    cols["landmarks_px"][:] = np.random.default_rng(0).uniform(20, 100, (N, 478, 2))
    res = np.linspace(1.0, 2.0, N)
    res[[3, 9]] = [8.0, 9.0]  # the two worst frames
    cols["reprojection_px"] = res
    cols["low_confidence"][[3, 4]] = True
    cols["interpolated"][10] = True
    cols["face_found"][10] = False
    meta = {"clip_id": clip_id, "hdtf3d_version": "test", "source": {"path": str(video)}, "fps": float(FPS),
            "width": W, "height": H, "assets": {}, "demo_assets": True, "config_hash": "t",
            "identity": {"shape": [0.0] * 100}, "audio": {"present": False}}  # fmt: skip
    with ShardWriter(layout.shard(clip_id), meta) as writer:
        writer.write_batch(cols)
    return res


def test_report_sections(tmp_path: Path) -> None:
    layout = ShardLayout.for_writing(tmp_path / "shards")
    video = _video(tmp_path / "clip.mp4")
    _shard(layout, "a_000", video)
    _shard(layout, "b_000", tmp_path / "gone.mp4")  # its source video is not there
    layout.failures.write_text(json.dumps({"clip_id": "c_000", "stage": "decode", "error": "MediaError",
                                           "message": "zero-byte file"}) + "\n")  # fmt: skip
    out = tmp_path / "report"
    result = CliRunner().invoke(main, ["report", str(layout.root), "-o", str(out), "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["overall"]["failed_clips"] == 1 and report["failures"][0]["clip_id"] == "c_000"
    assert report["overview"] == "overview.png" and (out / "overview.png").stat().st_size > 0
    a, b = report["clips"]
    assert a["worst_frames"]["picture"] == "a_000_worst.png" and (out / "a_000_worst.png").exists()
    assert "8 worst frames by residual" in a["worst_frames"]["caption"]
    assert b["worst_frames"]["picture"] is None and "not found: no pictures" in b["worst_frames"]["caption"]
    assert a["velocity_units"] == {"expression": "1/frame", "pose_jaw": "rad/frame",
                                   "cam_rotation": "rad/frame", "cam_translation": "m/frame"}
    page = (out / "index.html").read_text()
    assert "Failures (1)" in page and "zero-byte file" in page and "a_000_worst.png" in page
    assert "det_score" not in json.dumps(report)  # the flat detection-score line is gone


def test_runs_and_worst_frames(tmp_path: Path) -> None:
    assert runs(np.array([0, 1, 1, 0, 1], bool)) == [(1, 3), (4, 5)] and runs(np.zeros(3, bool)) == []
    layout = ShardLayout.for_writing(tmp_path / "s")
    _shard(layout, "a_000", tmp_path / "none.mp4")
    from hdtf3d.shards.reader import read_shard

    shard = read_shard(layout.shard("a_000"))
    assert worst_frames(shard, k=2).tolist() == [3, 9]

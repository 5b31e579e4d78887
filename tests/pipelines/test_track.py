"""End to end: `hdtf3d track` on the committed HDTF demo clip (first 2 s) and on bad input."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.shards.manifest import load_manifest
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_dir

#: stated bound for the demo assets (canonical mesh, not the subject's shape; 512x512 frames)
MEDIAN_RESIDUAL_BOUND_PX = 10.0


@pytest.fixture(scope="module")
def tracked(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    from tests.conftest import DEMO_CLIP

    out = tmp_path_factory.mktemp("track")
    res = CliRunner().invoke(main, ["track", str(DEMO_CLIP), "-o", str(out), "--end", "2", "--json"])
    assert res.exit_code == 0, res.output
    payload = json.loads(res.stdout[res.stdout.index("{") :])
    return out, payload


def test_demo_clip_shard_validates(tracked: tuple[Path, dict]) -> None:
    out, payload = tracked
    report = validate_dir(out)
    assert report.ok, [str(p) for p in report.problems]
    assert payload["num_frames"] == 50
    assert payload["face_ratio"] >= 0.95
    assert payload["residual_median_px"] < MEDIAN_RESIDUAL_BOUND_PX
    assert payload["demo_assets"] is True
    manifest = load_manifest(out)
    assert manifest["clips"]["hdtf_RD_Radio34_000"]["rows"] == 50


def test_demo_shard_contents(tracked: tuple[Path, dict]) -> None:
    out, _ = tracked
    shard = read_shard(out / "frames" / "hdtf_RD_Radio34_000.parquet")
    md = shard.metadata
    # --encoders auto with the demo weights: landmarks only, and the shard says so (issue 25)
    assert md["demo_assets"] is True and "encoders did not run" in md["demo_warning"]
    assert md["encoders"] == "off" and "encoder_coarse" not in md["assets"]
    assert md["expression_fit"]["expression_source"].startswith("landmark")
    # 2 s are too few frames for the audio-video offset: null values and the reason, never a guess
    offset = md["stats"]["av_offset"]
    assert offset["offset_frames"] is None and offset["confidence"] is None
    assert "usable frames" in offset["reason"]
    ts = shard.array("timestamp_s")
    np.testing.assert_allclose(np.diff(ts), 0.04, atol=1e-6)  # 25 fps presentation times
    lm = shard.array("landmarks_px")
    assert lm.shape == (50, 478, 2)
    box = shard.array("det_box_xyxy")
    inside = (lm[..., 0] >= box[:, None, 0] - 5) & (lm[..., 0] <= box[:, None, 2] + 5)
    assert inside.mean() > 0.95
    # the projected model lands on the detected landmarks: the camera is in front, focal positive
    assert (shard.array("cam_translation")[:, 2] > 0).all()
    assert (shard.array("focal_px") > 0).all()
    # frontal speaker: head rotation well below 45 degrees
    assert np.linalg.norm(shard.array("cam_rotation"), axis=1).max() < np.pi / 4
    assert (out / "audio" / "hdtf_RD_Radio34_000.wav").exists()


def test_zero_byte_video_fails_cleanly(tmp_path: Path) -> None:
    bad = tmp_path / "empty.mp4"
    bad.write_bytes(b"")
    out = tmp_path / "shards"
    res = CliRunner().invoke(main, ["track", str(bad), "-o", str(out)])
    assert res.exit_code == 3
    last = res.output.strip().splitlines()[-1]
    assert last.startswith(f"hdtf3d: error: {bad}: ")
    assert not out.exists() or not list(out.iterdir())


def test_no_face_video_exits_4_and_writes_nothing(tmp_path: Path) -> None:
    video = tmp_path / "noise.mp4"
    rng = np.random.default_rng(0)
    with av.open(str(video), "w") as c:
        s = c.add_stream("mpeg4", rate=25)
        s.width, s.height, s.pix_fmt = 128, 96, "yuv420p"
        for _ in range(10):
            img = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    out = tmp_path / "shards"
    res = CliRunner().invoke(main, ["track", str(video), "-o", str(out)])
    assert res.exit_code == 4, res.output
    assert "no face" in res.output
    assert not (out / "frames" / "noise.parquet").exists()


@pytest.mark.parametrize("name", ["lp_s18_1280x720.mp4", "vrt_face4.mp4"])
def test_shared_media_clip_tracks(name: str, tmp_path: Path) -> None:
    """Real 720p / 700x700 h264 clips from ../shared/media (skipped when absent)."""
    from tests.conftest import shared_media

    video = shared_media(name)
    out = tmp_path / "shards"
    res = CliRunner().invoke(main, ["track", str(video), "-o", str(out), "--end", "1.5", "--json"])
    assert res.exit_code == 0, res.output
    payload = json.loads(res.stdout[res.stdout.index("{") :])
    assert validate_dir(out).ok
    assert payload["face_ratio"] >= 0.95
    assert payload["residual_median_px"] < MEDIAN_RESIDUAL_BOUND_PX  # measured: 4.6 (720p), 3.2 (700²)


def test_face_gaps_are_interpolated_or_left_empty(tmp_path: Path) -> None:
    """Frames without a face: a short gap is filled by the smoother (interpolated), a long one stays NaN."""
    from tests.conftest import DEMO_CLIP

    short_gap, long_gap = range(10, 14), range(20, 40)  # smoother limit: max_gap_frames = 12
    video = tmp_path / "gappy.mp4"
    with av.open(str(DEMO_CLIP)) as src, av.open(str(video), "w") as dst:
        s = dst.add_stream("mpeg4", rate=25)
        s.width, s.height, s.pix_fmt = 512, 512, "yuv420p"
        s.options = {"qscale": "3"}
        for i, frame in enumerate(src.decode(video=0)):
            if i >= 50:
                break
            img = frame.to_ndarray(format="rgb24")
            if i in short_gap or i in long_gap:  # the face unrecognisable in 32-px blocks, the picture kept
                img = np.repeat(np.repeat(img.reshape(16, 32, 16, 32, 3).mean(axis=(1, 3)), 32, 0), 32, 1)
                img = img.astype(np.uint8)  # (black frames would be shot cuts: each side its own clip)
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                dst.mux(p)
        for p in s.encode():
            dst.mux(p)
    out = tmp_path / "shards"
    res = CliRunner().invoke(main, ["track", str(video), "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    report = validate_dir(out)
    assert report.ok, [str(p) for p in report.problems]
    shard = read_shard(out / "frames" / "gappy.parquet")
    found, interp = shard.array("face_found"), shard.array("interpolated")
    blank = np.zeros(50, bool)
    blank[list(short_gap) + list(long_gap)] = True
    assert not found[blank].any() and found[~blank].all()
    assert interp[list(short_gap)].all()
    expr, rot = shard.array("expression"), shard.array("cam_rotation")
    assert np.isfinite(expr[list(short_gap)]).all() and np.isfinite(rot[list(short_gap)]).all()
    assert not interp[list(long_gap)].any()
    assert np.isnan(expr[list(long_gap)]).all()
    assert np.isnan(shard.array("cam_translation")[list(long_gap)]).all()
    # the filled head pose is close to its neighbours (constant-velocity bridge over 4 frames)
    jump = np.linalg.norm(rot[list(short_gap)] - rot[9], axis=1)
    assert jump.max() < 0.1

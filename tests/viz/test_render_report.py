"""`hdtf3d render` / `hdtf3d report` on a short synthetic shard with a matching synthetic video."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.assets.registry import resolve_assets
from hdtf3d.checksums import sha256_file
from hdtf3d.cli import main
from hdtf3d.face_model.flame import FaceModel, load_face_model
from hdtf3d.face_model.landmarks import load_mediapipe_embedding
from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.writer import ShardWriter
from hdtf3d.viz.draw import DETECTED, OverlayStyle
from hdtf3d.viz.geometry import FrameParams, posed_pixels
from pipelines.render import render_shard

W, H, N, FPS = 320, 240, 8, 25


def _write_video(path: Path) -> None:
    with av.open(str(path), "w") as c:
        s = c.add_stream("mpeg4", rate=FPS)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        for _ in range(N):
            img = np.full((H, W, 3), 40, np.uint8)
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def _write_shard(path: Path, video: Path) -> np.ndarray:
    """A shard whose camera puts the demo model in the right half and whose detected landmarks form a
    known grid in the left half; returns the detected landmarks (N, 478, 2)."""
    cols = empty_columns(N, include_optional=False)
    n3 = np.zeros((N, 3))
    cols.update(
        clip_id=["synth"] * N,
        timestamp_s=np.arange(N) / FPS,
        face_found=np.ones(N, bool),
        num_faces=np.ones(N, np.int16),
        det_score=np.full(N, 0.9),
        landmark_confidence=np.full(N, 0.9),
        shape=np.zeros((N, 100)),
        expression=np.zeros((N, 50)),
        pose_global=n3,
        pose_neck=n3,
        pose_jaw=n3,
        pose_eye_left=n3,
        pose_eye_right=n3,
        albedo=np.zeros((N, 50)),
        light_sh=np.zeros((N, 9, 3)),
        cam_weak=np.tile([9.0, 0, 0], (N, 1)),
        cam_weak_full=np.tile([500.0, 240, 120], (N, 1)),
        cam_rotation=n3,
        cam_translation=np.tile([0.08, 0.0, 0.6], (N, 1)),
        focal_px=np.full(N, 300.0),
        principal_point_px=np.tile([W / 2, H / 2], (N, 1)),
        image_size=np.tile([W, H], (N, 1)),
        reprojection_px=np.full(N, 0.5),
        fit_ok=np.ones(N, bool),
        interpolated=np.zeros(N, bool),
        low_confidence=np.r_[np.zeros(N - 1, bool), True],
    )
    gx, gy = np.meshgrid(np.linspace(20, 130, 26), np.linspace(30, 210, 19))
    grid = np.stack([gx.ravel(), gy.ravel()], 1)[:478]
    lm = np.broadcast_to(grid, (N, 478, 2)).astype(np.float32)
    cols["landmarks_px"] = lm
    cols["det_box_xyxy"] = np.tile([15.0, 25.0, 135.0, 215.0], (N, 1))
    md = {
        "clip_id": "synth",
        "hdtf3d_version": "0.1.0",
        "source": {"path": str(video), "sha256": sha256_file(video)},
        "fps": float(FPS),
        "width": W,
        "height": H,
        "assets": {},
        "demo_assets": True,
        "config_hash": "test",
        "identity": {"shape": [0.0] * 100},
        "audio": {"present": False, "file": None, "sample_rate": None, "num_samples": 0},
    }
    with ShardWriter(path, md) as w:
        w.write_batch(cols)
    return lm


@pytest.fixture()
def synthetic(tmp_path: Path) -> tuple[Path, Path, np.ndarray]:
    video = tmp_path / "synth.mp4"
    _write_video(video)
    shard = tmp_path / "shards" / "synth.parquet"
    shard.parent.mkdir()
    return video, shard, _write_shard(shard, video)


def _decode(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as c:
        return [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]


def test_render_frame_count_and_landmark_pixels(
    synthetic: tuple[Path, Path, np.ndarray], tmp_path: Path
) -> None:
    video, shard, lm = synthetic
    out = tmp_path / "overlay.mp4"
    style = OverlayStyle(point_radius=2, draw_wireframe=False)
    res = render_shard(shard, video, resolve_assets(), out, tmp_path / "sheet.png", every=1, style=style)
    frames = _decode(out)
    assert len(frames) == N == res.frames_written
    assert (tmp_path / "sheet.png").stat().st_size > 0
    img = frames[0].astype(int)
    # detected landmarks are drawn green exactly where the shard says
    px = np.round(lm[0]).astype(int)
    rgb = img[px[:, 1], px[:, 0]]
    green = (rgb[:, 1] > rgb[:, 0] + 60) & (rgb[:, 1] > rgb[:, 2] + 60)
    assert green.mean() > 0.9
    assert DETECTED == (0, 255, 0)
    # background away from every drawing stays the video's grey
    assert np.abs(img[5:15, 150:170] - 40).max() < 12
    # the projected model landmarks (magenta) land where the camera puts them
    data = load_face_model(resolve_assets().path("face_model"))
    emb = load_mediapipe_embedding(resolve_assets().path("mediapipe_embedding"))
    z = np.zeros((1, 3))
    params = FrameParams(
        np.zeros(100),
        np.zeros((1, 50)),
        z,
        z,
        z,
        z,
        z,
        np.array([[0.08, 0, 0.6]]),
        np.array([300.0]),
        np.array([[W / 2, H / 2]]),
    )
    _, proj = posed_pixels(FaceModel(data), data, emb, params)
    q = np.round(proj[0]).astype(int)
    q = q[(q[:, 0] > 0) & (q[:, 0] < W) & (q[:, 1] > 0) & (q[:, 1] < H)]
    mag = img[q[:, 1], q[:, 0]]
    assert ((mag[:, 0] > mag[:, 1] + 60) & (mag[:, 2] > mag[:, 1] + 60)).mean() > 0.9
    # the last frame is flagged low-confidence: a red border
    last = frames[-1].astype(int)
    assert last[H // 2, 1, 0] > 150 and last[H // 2, 1, 1] < 120


def test_render_cli_and_report(synthetic: tuple[Path, Path, np.ndarray], tmp_path: Path) -> None:
    video, shard, _ = synthetic
    runner = CliRunner()
    res = runner.invoke(
        main,
        [
            "render",
            str(shard),
            "--video",
            str(video),
            "-o",
            str(tmp_path / "o.mp4"),
            "--every",
            "2",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["frames"] == N // 2
    assert len(_decode(tmp_path / "o.mp4")) == N // 2
    rep = runner.invoke(main, ["report", str(shard.parent), "-o", str(tmp_path / "report"), "--json"])
    assert rep.exit_code == 0, rep.output
    report = json.loads(rep.stdout)
    assert report["overall"]["frames"] == N
    assert report["clips"][0]["low_confidence_frames"] == 1
    assert report["clips"][0]["residual_median_px"] == pytest.approx(0.5)
    html = (tmp_path / "report" / "index.html").read_text()
    assert "synth_timeline.png" in html and (tmp_path / "report" / "synth_timeline.png").exists()


def test_render_refuses_another_video(synthetic: tuple[Path, Path, np.ndarray], tmp_path: Path) -> None:
    video, shard, _ = synthetic
    other = tmp_path / "other.mp4"
    other.write_bytes(video.read_bytes() + b"\0")
    res = CliRunner().invoke(
        main, ["render", str(shard), "--video", str(other), "-o", str(tmp_path / "o.mp4")]
    )
    assert res.exit_code == 3 and "is not the source video" in res.output
    assert not list(tmp_path.glob("*o.*mp4"))


def test_render_needs_an_output(synthetic: tuple[Path, Path, np.ndarray]) -> None:
    video, shard, _ = synthetic
    res = CliRunner().invoke(main, ["render", str(shard), "--video", str(video)])
    assert res.exit_code == 2
    assert "nothing to do" in res.output


def test_report_on_an_empty_directory_fails(tmp_path: Path) -> None:
    res = CliRunner().invoke(main, ["report", str(tmp_path), "-o", str(tmp_path / "report")])
    assert res.exit_code == 6 and "no shards" in res.output
    assert not (tmp_path / "report").exists()

"""`hdtf3d render SHARD -o out.mp4` without --video: the shaded model, audio muxed, one frame per row."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.fitting.projection import project_points
from hdtf3d.media.audio import wav_bytes
from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.writer import ShardWriter
from hdtf3d.viz.raster import SKIN, shade_mesh, triangle_shading

W, H, N, FPS, SR = 320, 240, 10, 25.0, 16000
CAM_T = np.array([0.0, 0.0, 0.45])


def _anim_shard(directory: Path) -> Path:
    """Rows 0-4 mouth closed, rows 5-9 jaw open (0.3 rad); a synthesised-style shard with a wav."""
    cols = empty_columns(N)
    z = np.zeros((N, 3), np.float32)
    jaw = z.copy()
    jaw[N // 2:, 0] = 0.3
    cols.update(clip_id=["anim"] * N, timestamp_s=np.arange(N) / FPS, shape=np.zeros((N, 100)),
                expression=np.zeros((N, 50)), pose_jaw=jaw, pose_neck=z, pose_eye_left=z, pose_eye_right=z,
                cam_rotation=z, cam_translation=np.tile(CAM_T, (N, 1)), focal_px=np.full(N, 300.0),
                principal_point_px=np.tile([W / 2, H / 2], (N, 1)), image_size=np.tile([W, H], (N, 1)),
                cam_weak_full=np.tile([300.0 / 0.45, W / 2, H / 2], (N, 1)))
    samples = 0.2 * np.sin(2 * np.pi * 440 * np.arange(int(N / FPS * SR)) / SR)
    (directory / "anim.wav").write_bytes(wav_bytes(samples, SR))
    md = {"clip_id": "anim", "hdtf3d_version": "test", "source": {"kind": "animate"}, "fps": FPS,
          "width": W, "height": H, "num_frames": N, "assets": {}, "demo_assets": True, "config_hash": "t",
          "identity": {"shape": [0.0] * 100}, "synthesised": True,
          "audio": {"present": True, "file": "anim.wav", "sample_rate": SR, "num_samples": len(samples)}}
    path = directory / "anim.parquet"
    with ShardWriter(path, md) as w:
        w.write_batch(cols)
    return path


def _px(y_m: float) -> int:
    """Image row of model point (0, y_m, 0.05) seen by the test camera (y up -> v down)."""
    p = project_points(np.array([[[0.0, y_m, 0.05]]]), np.zeros((1, 3)), CAM_T[None], 300.0,
                       np.array([W / 2, H / 2]))
    return int(round(p[0, 0, 1]))


def test_render_model_video_audio_and_mouth_pixels(tmp_path: Path) -> None:
    shard = _anim_shard(tmp_path)
    out = tmp_path / "anim.mp4"
    r = CliRunner().invoke(main, ["render", str(shard), "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    with av.open(str(out)) as c:
        assert len(c.streams.audio) == 1  # the shard's audio is muxed in
        frames = [f.to_ndarray(format="rgb24").astype(np.int16) for f in c.decode(video=0)]
    assert len(frames) == N and frames[0].shape == (H, W, 3)
    closed, opened = np.mean(frames[:4], axis=0), np.mean(frames[6:], axis=0)
    x0, x1 = W // 2 - 12, W // 2 + 12
    mouth = np.abs(opened - closed)[_px(-0.04):_px(-0.075), x0:x1].mean()
    forehead = np.abs(opened - closed)[_px(0.06):_px(0.02), x0:x1].mean()
    assert mouth > 15.0, mouth  # the lips part: skin becomes background / lip moves
    assert forehead < 2.0, forehead  # the upper face stays put (codec noise only)
    assert frames[0][_px(0.03), W // 2].mean() > 100  # the face is drawn (lit skin, not background)


def test_render_front_view(tmp_path: Path) -> None:
    shard = _anim_shard(tmp_path)
    r = CliRunner().invoke(main, ["render", str(shard), "--view", "front", "--png-grid",
                                  str(tmp_path / "g.png"), "--json"])
    assert r.exit_code == 0, r.output and (tmp_path / "g.png").exists()


def test_shade_mesh_culls_back_faces_and_draws_near_over_far() -> None:
    img = np.zeros((40, 40, 3), np.uint8)
    far = np.array([[-3, -3, 2.0], [3, -3, 2.0], [3, 3, 2.0], [-3, 3, 2.0]])  # facing the camera
    near = np.array([[-0.3, -0.3, 0.9], [0.3, -0.3, 1.1], [0.3, 0.3, 1.1], [-0.3, 0.3, 0.9]])  # tilted
    verts = np.concatenate([far, near])
    faces = np.array([[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]])
    cos, depth = triangle_shading(verts, faces)
    assert (cos > 0.5).all() and depth[0] > depth[2]
    px = verts[:, :2] / verts[:, 2:] * 10 + 20
    out = shade_mesh(img, verts, px, faces)
    base = np.asarray(SKIN, float)
    shade = [base * (0.25 + 0.75 * c) for c in cos]
    assert np.abs(out[20, 8] - shade[0]).max() <= 2 or np.abs(out[20, 8] - shade[1]).max() <= 2  # far
    assert min(np.abs(out[20, 20] - shade[k]).max() for k in (2, 3)) <= 2  # the near square on top
    flipped = shade_mesh(img, verts, px, faces[:, ::-1])  # wound the other way: facing away, culled
    assert flipped.sum() == 0

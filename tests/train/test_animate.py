"""Inference to a shard (validates) and emotion templates / manipulation."""

from __future__ import annotations

import json
import shutil
import wave
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.assets.registry import sha256_file, write_manifest
from hdtf3d.cli import main
from hdtf3d.errors import ShardError
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_shard
from hdtf3d.train.animate import AnimateConfig, animate
from hdtf3d.train.emotion import (
    MOUTH_DIMS,
    apply_emotion,
    build_templates,
    emotion_weights,
    load_templates,
    save_templates,
)
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.inference import predict_sequence
from hdtf3d.train.trainer import load_checkpoint


def _pq(directory: Path, clip_id: str) -> Path:
    return ShardLayout(directory).shard(clip_id)


def _wav(directory: Path, clip_id: str) -> Path:
    return ShardLayout(directory).wav(clip_id)


def _duration(wav: Path) -> float:
    with wave.open(str(wav)) as w:
        return w.getnframes() / w.getframerate()


def test_animate_writes_valid_shard(shard_dir: Path, trained_run: Path, geometry: FaceGeometry,
                                    tmp_path: Path) -> None:
    audio = _wav(shard_dir, "spkA_002")
    out = tmp_path / "anim_000.parquet"
    summary = animate(audio, trained_run / "last.pt", _pq(shard_dir, "spkA_000"),
                      _pq(shard_dir, "spkB_000"), out, geometry, AnimateConfig(fps=30.0, style=1))
    n = round(_duration(audio) * 30.0)
    assert summary["frames"] == n
    assert validate_shard(out) == []
    s = read_shard(out)
    assert s.num_frames == n and s.metadata["synthesised"] is True
    assert np.allclose(np.diff(s.array("timestamp_s")), 1 / 30.0)
    # synthesised rows: nothing detected or fitted -> flags false, measurements NaN (never 0 / true)
    for flag in ("face_found", "fit_ok", "interpolated"):
        assert not s.array(flag).any(), flag
    for name in ("reprojection_px", "det_score", "landmark_confidence", "det_box_xyxy", "cam_weak"):
        assert np.isnan(s.array(name)).all(), name
    for name in ("expression", "pose_jaw", "shape", "cam_rotation", "cam_translation", "focal_px"):
        assert np.isfinite(s.array(name)).all(), name
    ids = geometry.embedding.landmark_ids
    assert np.isfinite(s.array("landmarks_px")[:, ids]).all()
    assert (tmp_path / "anim_000.wav").exists()


def _tone_wav(path: Path, seconds: float) -> None:
    from hdtf3d.media.audio import wav_bytes

    t = np.arange(int(seconds * 16000)) / 16000
    path.write_bytes(wav_bytes(0.3 * np.sin(2 * np.pi * 440 * t), 16000))


def test_animate_camera_follows_the_source_frame_by_frame(trained_run: Path, geometry: FaceGeometry,
                                                          tmp_path: Path) -> None:
    from .conftest import write_clip

    cams = tmp_path / "cams"
    cams.mkdir()
    write_clip(cams, "spkA_000", "train", n=40, seed=0, geometry=geometry, moving_camera=True)
    src = read_shard(_pq(cams, "spkA_000"))
    src_rot, src_tr = src.array("cam_rotation"), src.array("cam_translation")
    span = float(src.array("timestamp_s")[-1])  # 39 / 25 = 1.56 s
    audio = tmp_path / "talk.wav"
    _tone_wav(audio, 2.5 * span)  # longer than the camera clip: ping-pong
    out = tmp_path / "anim.parquet"
    summary = animate(audio, trained_run / "last.pt", _pq(cams, "spkA_000"), _pq(cams, "spkA_000"),
                      out, geometry, AnimateConfig(fps=25.0))
    assert summary["camera_pingpong"] is True and validate_shard(out) == []
    s = read_shard(out)
    rot, tr = s.array("cam_rotation"), s.array("cam_translation")
    assert s.num_frames > 80 and np.std(rot[:, 1]) > 0.05  # the head moves (no repeated median)
    # same fps: the first 40 frames are the source's cameras, then it plays backwards, then forwards again
    assert np.allclose(rot[:40], src_rot, atol=1e-5) and np.allclose(tr[:40], src_tr, atol=1e-6)
    assert np.allclose(rot[40:79], src_rot[38::-1], atol=1e-5)  # frame 39 + k plays source 39 - k
    assert np.allclose(rot[78:], src_rot[:s.num_frames - 78], atol=1e-5)
    # another fps: the camera is interpolated at the output times
    out30 = tmp_path / "anim30.parquet"
    animate(audio, trained_run / "last.pt", _pq(cams, "spkA_000"), _pq(cams, "spkA_000"), out30,
            geometry, AnimateConfig(fps=30.0))
    s30 = read_shard(out30)
    t30 = s30.array("timestamp_s")[:40]
    inside = t30 <= span
    expect = np.interp(t30[inside], src.array("timestamp_s"), src_tr[:, 0])
    assert np.allclose(s30.array("cam_translation")[:40][inside, 0], expect, atol=1e-6)
    assert np.corrcoef(s30.array("cam_rotation")[:40][inside, 1],
                       0.15 * np.sin(2 * np.pi * t30[inside] / 1.2))[0, 1] > 0.999


def test_pingpong_times() -> None:
    from hdtf3d.train.animate import pingpong_times

    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    assert np.allclose(pingpong_times(t, 10.0, 1.0), [10.0, 10.5, 11.0, 10.5, 10.0, 10.5, 11.0])
    assert np.allclose(pingpong_times(t, 3.0, 0.0), 3.0)  # a one-frame camera is held


def test_animate_refuses_to_overwrite_its_audio(shard_dir: Path, trained_run: Path, geometry: FaceGeometry,
                                               tmp_path: Path) -> None:
    audio = tmp_path / "talk.wav"
    shutil.copy(_wav(shard_dir, "spkA_002"), audio)
    before = audio.read_bytes()
    with pytest.raises(ShardError, match="would overwrite the input audio"):
        animate(audio, trained_run / "last.pt", _pq(shard_dir, "spkA_000"),
                _pq(shard_dir, "spkB_000"), tmp_path / "talk.parquet", geometry, AnimateConfig(style=0))
    assert audio.read_bytes() == before and not (tmp_path / "talk.parquet").exists()


def test_predict_sequence_covers_every_frame(trained_run: Path) -> None:
    model = load_checkpoint(trained_run / "last.pt").model
    mel = np.random.default_rng(0).normal(size=(14, 16, 80)).astype(np.float32)
    e, j = predict_sequence(model, mel, 0)
    assert e.shape == (14, 50) and j.shape == (14, 3)
    e_head, _ = predict_sequence(model, mel[:12], 0)  # T = 6, hop 3: frames 0-7 lie in the same windows
    assert np.allclose(e[:8], e_head[:8], atol=1e-5) and not np.allclose(e[8:12], e_head[8:12], atol=1e-5)
    e_one, _ = predict_sequence(model, mel[:6], 0)  # a short input: edge-padded to one window
    assert e_one.shape == (6, 50) and np.isfinite(e_one).all()
    e_short, _ = predict_sequence(model, mel[:3], 0)
    assert e_short.shape == (3, 50)


def test_emotion_mask_leaves_mouth_dims() -> None:
    rng = np.random.default_rng(1)
    psi, template = rng.normal(size=(5, 50)).astype(np.float32), rng.normal(size=50).astype(np.float32)
    out = apply_emotion(psi, template, 0.7)
    assert np.array_equal(out[:, list(MOUTH_DIMS)], psi[:, list(MOUTH_DIMS)])  # paper dims 1 and 4
    others = [i for i in range(50) if i not in MOUTH_DIMS]
    assert np.allclose(out[:, others], psi[:, others] + 0.7 * template[others], atol=1e-6)
    for bad in (-0.1, 1.01):
        with pytest.raises(ValueError):
            emotion_weights(bad)


def test_emotion_templates_average_labelled_frames(shard_dir: Path, tmp_path: Path) -> None:
    labels = tmp_path / "labels.csv"
    labels.write_text("clip_id,frame_index,emotion\nspkA_000,0,happy\nspkA_000,7,happy\n"
                      "spkB_000,3,angry\nspkA_001,39,angry\n")  # frame 39 of spkA_001 has no face
    psi_a, psi_b = read_shard(_pq(shard_dir, "spkA_000")), read_shard(_pq(shard_dir, "spkB_000"))
    for source in ("expression_coarse", "expression"):  # default first: E_c's psi, as the paper
        t = build_templates(shard_dir, labels, source) if source == "expression" else \
            build_templates(shard_dir, labels)
        assert t.names == ["angry", "happy"] and t.counts.tolist() == [1, 2] and t.source == source
        happy = (psi_a.array(source)[0] + psi_a.array(source)[7]) / 2
        assert np.allclose(t.template("happy"), happy, atol=1e-6)
        assert np.allclose(t.template("angry"), psi_b.array(source)[3], atol=1e-6)
        path = tmp_path / "t.npz"
        path.write_bytes(save_templates(t))
        back = load_templates(path)
        assert np.array_equal(back.templates, t.templates) and back.source == source
    assert not np.allclose(psi_a.array("expression_coarse")[0], psi_a.array("expression")[0])


def test_emotion_template_without_coarse_column_fails_loudly(shard_dir: Path, geometry: FaceGeometry,
                                                             tmp_path: Path) -> None:
    from .conftest import write_clip

    d = tmp_path / "shards"
    d.mkdir()
    write_clip(d, "spkC_000", "train", n=12, seed=9, geometry=geometry, coarse=False)
    labels = tmp_path / "labels.csv"
    labels.write_text("clip_id,frame_index,emotion\nspkC_000,2,sad\n")
    with pytest.raises(ShardError, match="use --source expression"):
        build_templates(d, labels)
    assert build_templates(d, labels, "expression").counts.tolist() == [1]


def test_cli_emotion_template_and_weight_range(shard_dir: Path, tmp_path: Path) -> None:
    labels = tmp_path / "labels.csv"
    labels.write_text("clip_id,frame_index,emotion\nspkA_000,1,sad\n")
    out = tmp_path / "templates.npz"
    r = CliRunner().invoke(main, ["emotion-template", str(shard_dir), "--labels", str(labels), "-o", str(out),
                                  "--json"])
    assert r.exit_code == 0, r.output
    assert load_templates(out).names == ["sad"]
    base = ["animate", str(_wav(shard_dir, "spkA_002")), "--checkpoint", str(labels), "--reference",
            str(_pq(shard_dir, "spkA_000")), "--camera-from", str(_pq(shard_dir, "spkA_000")),
            "-o", str(tmp_path / "x.parquet"), "--emotion", "sad", "--templates", str(out)]
    for bad in ("1.5", "-0.2"):
        r = CliRunner().invoke(main, [*base, "--emotion-weight", bad])
        assert r.exit_code == 2 and "emotion-weight" in r.output
    bad_labels = tmp_path / "bad.csv"
    bad_labels.write_text("clip,frame\nx,1\n")
    r = CliRunner().invoke(main, ["emotion-template", str(shard_dir), "--labels", str(bad_labels), "-o",
                                  str(out)])
    assert r.exit_code == 2 and "header" in r.output


def _assets_dir(face_assets: tuple[Path, Path], directory: Path) -> Path:
    """An --assets folder holding the test face model + embedding with their sha256 in manifest.json."""
    entries = {}
    for asset_id, src in zip(("face_model", "mediapipe_embedding"), face_assets, strict=True):
        shutil.copy(src, directory / src.name)
        entries[asset_id] = {"file": src.name, "sha256": sha256_file(directory / src.name), "demo": True}
    write_manifest(directory, entries)
    return directory


def test_cli_evaluate_and_animate(shard_dir: Path, trained_run: Path, face_assets: tuple[Path, Path],
                                  tmp_path: Path) -> None:
    demo = _assets_dir(face_assets, tmp_path)
    ckpt = str(trained_run / "last.pt")
    r = CliRunner().invoke(main, ["evaluate", ckpt, str(shard_dir), "--assets", str(demo), "--json"])
    assert r.exit_code == 0, r.output
    metrics = json.loads(r.output)
    assert {"LDE", "LVE", "EDE", "EVE", "LDE_mm"} <= set(metrics["model"]) and metrics["face_model"]
    out = tmp_path / "cli_anim.parquet"
    r = CliRunner().invoke(main, ["animate", str(_wav(shard_dir, "spkA_002")), "--checkpoint", ckpt,
                                  "--style", "neutral", "--reference", str(_pq(shard_dir, "spkA_000")),
                                  "--camera-from", str(_pq(shard_dir, "spkA_001")), "-o", str(out),
                                  "--assets", str(demo), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["frames"] == round(_duration(_wav(shard_dir, "spkA_002")) * 25)
    assert validate_shard(out) == []
    assert read_shard(out).metadata["demo_assets"] is True
    assert read_shard(out).metadata["source"]["style_speaker"] == "neutral"
    r = CliRunner().invoke(main, ["evaluate", ckpt, str(shard_dir), "--assets", str(demo), "--style", "9"])
    assert r.exit_code == 6 and "style 9" in r.output


def test_speaker_mean_from_the_reference_moves_the_rest_position(
        shard_dir: Path, trained_run: Path, geometry: FaceGeometry, tmp_path: Path) -> None:
    from hdtf3d.train.animate import reference_mean
    from hdtf3d.train.checkpoints import load_checkpoint
    from hdtf3d.train.inference import resolve_style, style_offset

    audio, ref, cam = _wav(shard_dir, "spkA_002"), _pq(shard_dir, "spkB_000"), _pq(shard_dir, "spkA_000")
    runs = {}
    for how in ("style", "reference"):
        out = tmp_path / f"{how}.parquet"
        animate(audio, trained_run / "last.pt", ref, cam, out, geometry,
                AnimateConfig(style="neutral", speaker_mean=how))
        runs[how] = read_shard(out)
        assert runs[how].metadata["source"]["speaker_mean"] == how
    ckpt = load_checkpoint(trained_run / "last.pt")
    stored_e, stored_j = style_offset(ckpt, resolve_style(ckpt, "neutral"))
    own_e, own_j = reference_mean(read_shard(ref), ref)
    # the same predicted motion, added to another rest position: the difference is the means' difference
    diff_e = runs["reference"].array("expression") - runs["style"].array("expression")
    diff_j = runs["reference"].array("pose_jaw") - runs["style"].array("pose_jaw")
    np.testing.assert_allclose(diff_e, np.broadcast_to(own_e - stored_e, diff_e.shape), atol=1e-5)
    np.testing.assert_allclose(diff_j, np.broadcast_to(own_j - stored_j, diff_j.shape), atol=1e-5)
    with pytest.raises(ValueError, match="speaker_mean"):
        animate(audio, trained_run / "last.pt", ref, cam, tmp_path / "x.parquet", geometry,
                AnimateConfig(speaker_mean="mine"))

"""`hdtf3d track --encoders off` (landmarks only) and `--expression-fit off` on the demo clip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.fitting.clip_tail import ENCODER_COLUMNS, JITTER_ENCODER, JITTER_FIT
from hdtf3d.shards.layout import shard_paths
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_dir


def _track(out: Path, *extra: str) -> dict:
    from tests.conftest import DEMO_CLIP

    res = CliRunner().invoke(main, ["track", str(DEMO_CLIP), "-o", str(out), "--end", "1", "--json", *extra])
    assert res.exit_code == 0, res.output
    assert validate_dir(out).ok
    return read_shard(shard_paths(out, DEMO_CLIP.stem)[0]).metadata


def _assert_jitter_of(stats: dict, source: str) -> None:
    """jitter_raw measures ``source`` before smoothing, the same quantity as jitter_smoothed."""
    assert stats["jitter_source"] == source
    assert 0 < stats["jitter_smoothed"] <= stats["jitter_raw"], stats  # smoothing damps, same units


def test_track_summary_names_the_jitter_source() -> None:
    from hdtf3d.cli.track import _summary_lines
    from pipelines.track import TrackResult

    r = TrackResult(clip_id="c", shard_path=Path("c.parquet"), wav_path=None, num_frames=2, face_ratio=1.0,
                    residual_median_px=1.0, residual_p95_px=2.0, jitter_raw=0.31, jitter_smoothed=0.12,
                    wall_s=1.0, fps=2.0, demo_assets=True, config_hash="h", duration_s=0.08,
                    jitter_source=JITTER_FIT)  # fmt: skip
    (line,) = [x for x in _summary_lines(r) if x.startswith("jitter")]
    assert f"{JITTER_FIT} 0.3100 -> smoothed 0.1200" in line


@pytest.mark.slow
def test_landmarks_only_loads_no_encoder_and_nulls_their_columns(tmp_path: Path, monkeypatch) -> None:
    import pipelines.track_frames as track_mod
    from tests.conftest import DEMO_CLIP

    def refuse(*_a: object, **_k: object) -> None:
        raise AssertionError("an encoder session was opened with --encoders off")

    monkeypatch.setattr(track_mod, "EmocaEncoders", refuse)
    track_mod._load_models.cache_clear()
    md = _track(tmp_path / "lm", "--encoders", "off")
    assert md["encoders"] == "off"
    assert md["expression_fit"]["expression_source"] == "landmarks"
    assert md["expression_fit"]["prior_mean"] == "zero"
    assert md["identity"]["albedo"] is None and len(md["identity"]["shape"]) == 100
    shard = read_shard(shard_paths(tmp_path / "lm", DEMO_CLIP.stem)[0])
    found = shard.array("face_found")
    for name in ENCODER_COLUMNS:
        assert shard.table.column(name).null_count == shard.num_frames, name
    assert np.isfinite(shard.array("expression")[found]).all()
    assert np.isfinite(shard.array("lip_residual_px")[found]).all()
    assert md["stats"]["lip"]["lip_r"] > 0.8  # 25 frames of the demo clip, mouth moving
    _assert_jitter_of(md["stats"], JITTER_FIT)


@pytest.mark.slow
def test_expression_fit_off_is_the_encoder_pipeline(tmp_path: Path) -> None:
    from tests.conftest import DEMO_CLIP

    md = _track(tmp_path / "enc", "--expression-fit", "off")
    assert md["expression_fit"]["expression_source"] == "encoder" and md["encoders"] == "on"
    assert md["config"]["expression_fit"]["enabled"] is False
    _assert_jitter_of(md["stats"], JITTER_ENCODER)
    shard = read_shard(shard_paths(tmp_path / "enc", DEMO_CLIP.stem)[0])
    found = shard.array("face_found")
    assert np.all(shard.array("pose_eye_left")[found] == 0)  # EMOCA predicts no eye pose
    raw = shard.array("expression_encoder")[found]
    assert np.isfinite(raw).all() and not np.allclose(raw, shard.array("expression")[found])  # smoothed


def test_both_off_is_a_usage_error(tmp_path: Path) -> None:
    from tests.conftest import DEMO_CLIP

    res = CliRunner().invoke(main, ["track", str(DEMO_CLIP), "-o", str(tmp_path), "--encoders", "off",
                                    "--expression-fit", "off"])  # fmt: skip
    assert res.exit_code != 0 and "--expression-fit on" in res.output
    assert json.dumps({}) == "{}" and not any(tmp_path.iterdir())


def _demo_assets_without_encoder_files(root: Path) -> Path:
    """The bundled demo asset folder as if the encoders were never built: same manifest (encoder entries
    included), the other models linked, no ``encoders/`` folder at all."""
    from hdtf3d.assets import registry

    root.mkdir()
    for name in ("face_model", "mediapipe"):
        (root / name).symlink_to(registry.BUNDLED_DIR / name, target_is_directory=True)
    (root / registry.MANIFEST_NAME).write_text((registry.BUNDLED_DIR / registry.MANIFEST_NAME).read_text())
    return root


@pytest.mark.slow
def test_landmarks_only_needs_no_encoder_files(tmp_path: Path, monkeypatch) -> None:
    import pipelines.track as track_mod
    from hdtf3d.assets import registry
    from tests.conftest import DEMO_CLIP

    monkeypatch.setattr(registry, "BUNDLED_DIR", _demo_assets_without_encoder_files(tmp_path / "assets"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # no user-installed assets either
    monkeypatch.delenv(registry.ENV_VAR, raising=False)

    def refuse(*_a: object, **_k: object) -> None:
        raise AssertionError("encoder files were looked at with --encoders off")

    monkeypatch.setattr(track_mod, "plan_precision", refuse)
    md = _track(tmp_path / "lm", "--encoders", "off")
    assert md["encoders"] == "off" and md["encoder_runtime"] is None
    assert md["config"]["encoders"] is False and md["config"]["encoder_session"]["precision"] == "off"
    assert not any(k.startswith("encoder_") for k in md["assets"])  # only what was used is recorded
    off_flags = _track(tmp_path / "lm2", "--encoders", "off", "--precision", "fp32")  # encoder flags: moot
    assert off_flags["config_hash"] == md["config_hash"]

    auto = CliRunner().invoke(main, ["track", str(DEMO_CLIP), "-o", str(tmp_path / "auto"), "--end", "1"])
    assert auto.exit_code == 0 and "encoders: auto -> off" in auto.output, auto.output
    res = CliRunner().invoke(main, ["track", str(DEMO_CLIP), "-o", str(tmp_path / "enc"), "--end", "1",
                                    "--encoders", "on"])  # fmt: skip
    assert res.exit_code == 5, res.output
    assert "encoder_coarse" in res.output and "missing" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "enc" / "frames").exists()

"""Shot cuts end to end (issue 23): real clips concatenated at frame 100 (two speakers; one speaker from two
framings) are tracked into one clip per shot, ``<clip>_s0`` / ``<clip>_s1``, and nothing of the fit spans
the cut: the camera does not ramp, each side has its own shape, the residual next to the cut is that of
its shot. The same interval tracked with splitting off is the control that shows what each check catches."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d import read_shard
from hdtf3d.assets.registry import resolve_assets
from hdtf3d.cli import main
from hdtf3d.media.audio import load_audio
from hdtf3d.quality.segments import SegmentConfig
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.reader import Shard
from pipelines.track import ClipSpec, TrackConfig, TrackResult, track_clip, used_assets
from tests.conftest import DEMO_CLIP, shared_media
from tests.video_files import decoded_frames, encode_av

pytestmark = pytest.mark.slow
FPS, RATE, CUT = 25, 16000, 100
CONFIG = TrackConfig(encoders=False)  # landmark fit (what `track` runs with the demo assets)


def _part(src: Path, start: int, n: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames start..start+n-1 of ``src`` and its audio over the same span (16 kHz mono)."""
    audio = load_audio(src, start / FPS, (start + n) / FPS)
    assert audio is not None
    return decoded_frames(src, start, n), audio.samples[: n * RATE // FPS]


def _zoomed(frames: list[np.ndarray]) -> list[np.ndarray]:
    """A 70 % centre crop scaled back to full size: the same studio from a closer camera."""
    import cv2

    h, w = frames[0].shape[:2]
    y, x = int(0.15 * h), int(0.15 * w)
    return [cv2.resize(f[y : h - y, x : w - x], (w, h), interpolation=cv2.INTER_AREA) for f in frames]


def _track(video: Path, out: Path, config: TrackConfig = CONFIG) -> TrackResult:
    ShardLayout.for_writing(out)
    return track_clip(ClipSpec(video.stem, video), out, config, used_assets(config, resolve_assets(None)))


def _joined(result: TrackResult, column: str) -> np.ndarray:
    return np.concatenate([read_shard(r.shard_path).array(column) for r in (result.shots or [result])])


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """two: the demo speaker then another one; reframed: the demo speaker, then closer; alone: the demo
    speaker's first 100 frames by themselves (all re-encoded alike, with their own audio)."""
    other = shared_media("corpus/sadtalker_wda_bobmenendez_000.mp4")
    root = tmp_path_factory.mktemp("shots")
    a, b, later = _part(DEMO_CLIP, 0, CUT), _part(other, 0, CUT), _part(DEMO_CLIP, CUT, CUT)
    return {
        "two": encode_av(root / "two.mkv", a[0] + b[0], np.concatenate([a[1], b[1]])),
        "reframed": encode_av(root / "reframed.mkv", a[0] + _zoomed(later[0]),
                              np.concatenate([a[1], later[1]])),
        "alone": encode_av(root / "alone.mkv", a[0], a[1]),
    }


@pytest.fixture(scope="module")
def tracked(videos: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, TrackResult]:
    root = tmp_path_factory.mktemp("tracked")
    whole = replace(CONFIG, segments=SegmentConfig(enabled=False))
    return {
        "two": _track(videos["two"], root / "two"),
        "two_whole": _track(videos["two"], root / "two_whole", whole),
        "reframed": _track(videos["reframed"], root / "reframed"),
        "reframed_whole": _track(videos["reframed"], root / "reframed_whole", whole),
        "alone": _track(videos["alone"], root / "alone"),
    }


def _cut_of(shards: list[Shard]) -> int:
    cuts = shards[0].metadata["stats"]["shots"]["cuts"]
    assert len(cuts) == 1 and all(s.metadata["stats"]["shots"]["cuts"] == cuts for s in shards)
    return int(cuts[0]["frame"])


@pytest.mark.parametrize("name", ["two", "reframed"])
def test_split_at_the_cut_into_one_clip_per_shot(tracked: dict[str, TrackResult], name: str) -> None:
    res = tracked[name]
    assert [r.clip_id for r in res.shots] == [f"{name}_s0", f"{name}_s1"]
    shards = [read_shard(r.shard_path) for r in res.shots]
    cut = _cut_of(shards)
    assert abs(cut - CUT) <= 1
    assert [s.num_frames for s in shards] == [cut, 2 * CUT - cut]
    for k, s in enumerate(shards):
        assert (s.array("shot_index") == k).all()
        assert s.array("shot_cut").tolist() == [k == 1] + [False] * (s.num_frames - 1)
        assert s.array("timestamp_s")[0] == 0.0  # each shot's time (and wav) starts at its first frame
        assert s.metadata["stats"]["shots"]["clips"] == [f"{name}_s0", f"{name}_s1"]
    assert shards[1].metadata["stats"]["shots"]["cut"] in ("image", "face")
    assert shards[1].metadata["stats"]["shots"]["start_s"] == pytest.approx(cut / FPS, abs=1e-6)
    whole = tracked[f"{name}_whole"]
    assert whole.shots == [] and read_shard(whole.shard_path).metadata["stats"]["shots"]["cuts"] == []


@pytest.mark.parametrize("name", ["two", "reframed"])
def test_the_shot_before_the_cut_is_fitted_as_if_alone(tracked: dict[str, TrackResult], name: str) -> None:
    """Camera rotation, translation and the clip shape of shot 0 are those of its frames tracked alone;
    fitted over the cut (the control) they are pulled towards the other shot."""
    first = read_shard(tracked[name].shots[0].shard_path)
    alone = read_shard(tracked["alone"].shard_path)
    whole = read_shard(tracked[f"{name}_whole"].shard_path)
    cut = first.num_frames
    last = slice(cut - 5, cut)
    for column, tol in (("cam_rotation", np.radians(0.5)), ("cam_translation", None)):
        ref = alone.array(column)[last]
        split_err = np.abs(first.array(column)[last] - ref).max()
        whole_err = np.abs(whole.array(column)[last] - ref).max()
        assert split_err < 0.25 * whole_err, column  # no ramp towards the other shot
        if tol is not None:
            assert split_err < tol
    beta = {k: np.asarray(s.metadata["identity"]["shape"], float) for k, s in
            (("first", first), ("alone", alone), ("whole", whole))}  # fmt: skip
    own, blended = (np.linalg.norm(beta[k] - beta["alone"]) for k in ("first", "whole"))
    assert own < 0.25 * blended


@pytest.mark.parametrize("name", ["two", "reframed"])
def test_each_side_has_its_own_shape_and_focal(tracked: dict[str, TrackResult], name: str) -> None:
    s0, s1 = (read_shard(r.shard_path) for r in tracked[name].shots)
    b0, b1 = (np.asarray(s.metadata["identity"]["shape"], float) for s in (s0, s1))
    assert np.linalg.norm(b0 - b1) > 0.1 * max(np.linalg.norm(b0), np.linalg.norm(b1))
    assert s0.array("focal_px")[0] != s1.array("focal_px")[0]


@pytest.mark.parametrize("name", ["two", "reframed"])
def test_residual_next_to_the_cut_is_that_of_its_shot(tracked: dict[str, TrackResult], name: str) -> None:
    res = _joined(tracked[name], "reprojection_px")
    cut = read_shard(tracked[name].shots[0].shard_path).num_frames
    for lo, hi, near in ((0, cut, slice(cut - 4, cut)), (cut, 2 * CUT, slice(cut, cut + 4))):
        shot = res[lo:hi]
        assert res[near].max() <= np.percentile(shot, 95) + 0.5, (lo, res[near], np.percentile(shot, 95))
    whole = read_shard(tracked[f"{name}_whole"].shard_path).array("reprojection_px")
    assert whole[cut - 4 : cut + 4].max() > np.percentile(res, 95) + 0.5  # the control: raised at the cut


def test_track_command_publishes_and_validates_every_shot(videos: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    earlier = ["track", str(videos["alone"]), "--clip-id", "two", "-o", str(out), "--no-progress"]
    assert CliRunner().invoke(main, earlier).exit_code == 0  # a clip 'two' of an earlier, other split
    run = CliRunner().invoke(main, ["track", str(videos["two"]), "-o", str(out), "--no-progress", "--json"])
    assert run.exit_code == 0, run.output
    result = json.loads(run.stdout)
    assert [s["clip_id"] for s in result["shots"]] == ["two_s0", "two_s1"]
    manifest = json.loads((out / "_manifest.json").read_text())["clips"]
    assert sorted(manifest) == ["two_s0", "two_s1"]  # the earlier 'two' replaced
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["two_s0.parquet", "two_s1.parquet"]
    for k, cid in enumerate(("two_s0", "two_s1")):
        assert manifest[cid]["shot"] == {"of": "two", "index": k, "clips": ["two_s0", "two_s1"]}
        assert manifest[cid]["speaker"] == "two"  # one source, one speaker: never split across train/test
    frames = sum(manifest[c]["rows"] for c in manifest)
    assert frames == 2 * CUT
    wav_s = sum(manifest[c]["duration_s"] for c in manifest)
    assert wav_s == pytest.approx(2 * CUT / FPS, abs=1e-6)
    check = CliRunner().invoke(main, ["validate", str(out)])
    assert check.exit_code == 0, check.output
    shown = CliRunner().invoke(main, ["report", str(out), "-o", str(tmp_path / "report")])
    assert shown.exit_code == 0, shown.output
    clips = json.loads((tmp_path / "report" / "report.json").read_text())["clips"]
    assert [(c["clip_id"], c["shot"]["index"], c["shot"]["cut"]) for c in clips] == [
        ("two_s0", 0, None), ("two_s1", 1, "image")]
    assert "1 of 2 from frame" in (tmp_path / "report" / "index.html").read_text()


def test_skip_beyond_max_av_offset_leaves_out_that_shot_only(tmp_path: Path) -> None:
    """--av-offset-action skip on a split interval: the shot whose audio is 8 frames late is not
    published, the other one is, and its footer lists only itself."""
    from hdtf3d.quality.av_offset import AvOffsetConfig

    first, second = shared_media("corpus/mimictalk_german_20s.mp4"), \
        shared_media("corpus/sadtalker_wda_bobmenendez_000.mp4")  # fmt: skip
    a, b = _part(first, 0, CUT), _part(second, 0, CUT)
    late = np.concatenate([np.zeros(8 * RATE // FPS, np.float32), b[1]])[: len(b[1])]
    video = encode_av(tmp_path / "late.mkv", a[0] + b[0], np.concatenate([a[1], late]))
    config = replace(CONFIG, av_offset=AvOffsetConfig(max_offset_frames=3.0, beyond_max="skip"))
    res = _track(video, tmp_path / "out", config)
    assert res.clip_id == "late_s0" and res.shots == []
    assert any("late_s1" in w and "not published" in w for w in res.warnings)
    stats = read_shard(res.shard_path).metadata["stats"]
    assert stats["shots"]["clips"] == ["late_s0"] and stats["shots"]["segments"] == 2
    assert abs(stats["av_offset"]["offset_frames"]) <= 3.0
    assert sorted(p.name for p in (tmp_path / "out" / "frames").iterdir()) == ["late_s0.parquet"]

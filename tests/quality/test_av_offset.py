"""Audio-video offset (hdtf3d.quality.av_offset): known lags recovered on synthetic speech, shifts found on
real clips (skipped without the shared media), and what is not measured is None with a reason."""

from __future__ import annotations

import wave
from pathlib import Path

import numpy as np
import pytest

from hdtf3d.quality.av_offset import (
    INNER_LIP,
    NATURAL_LEAD_S,
    AvOffset,
    AvOffsetConfig,
    decide,
    estimate_av_offset,
    mouth_opening,
    shift_audio,
)
from tests.synthetic_speech import SR, synthetic_talking_clip


@pytest.mark.parametrize("lag", [-6, -3, 0, 2, 5, 9])
def test_known_lag_is_recovered_within_half_a_frame(lag: int) -> None:
    lm, ff, samples, ts = synthetic_talking_clip(lag, seed=lag + 10)
    est = estimate_av_offset(lm, ff, samples, SR, ts, 25.0)
    assert est.reason is None and est.raw_lag_frames is not None and est.offset_frames is not None
    assert abs(est.raw_lag_frames - lag) <= 0.5, est
    assert est.offset_frames == pytest.approx(est.raw_lag_frames - NATURAL_LEAD_S * 25.0)
    assert est.confidence is not None and est.confidence > 0.1


def test_shifting_the_audio_moves_the_estimate_by_the_shift() -> None:
    lm, ff, samples, ts = synthetic_talking_clip(1, seed=3)
    base = estimate_av_offset(lm, ff, samples, SR, ts, 25.0).raw_lag_frames
    for shift in (-6, -3, 3, 6):
        moved = estimate_av_offset(lm, ff, shift_audio(samples, SR, shift / 25.0), SR, ts, 25.0)
        assert base is not None and moved.raw_lag_frames is not None
        assert abs(moved.raw_lag_frames - base - shift) <= 1.0, (shift, moved)


def test_missing_faces_are_left_out_not_invented() -> None:
    lm, ff, samples, ts = synthetic_talking_clip(2, seed=5)
    lm[40:60] = np.nan
    ff[40:60] = False
    est = estimate_av_offset(lm, ff, samples, SR, ts, 25.0)
    assert est.raw_lag_frames is not None and abs(est.raw_lag_frames - 2) <= 0.5


@pytest.mark.parametrize(("change", "reason"), [
    ("silent", "no sound"),
    ("short", "usable frames"),
    ("still", "do not move"),
    ("noface", "usable frames"),
])
def test_what_cannot_be_measured_is_none_with_the_reason(change: str, reason: str) -> None:
    lm, ff, samples, ts = synthetic_talking_clip(0, seed=7)
    if change == "silent":
        samples = np.zeros_like(samples)
    elif change == "short":
        lm, ff, ts = lm[:70], ff[:70], ts[:70]
    elif change == "still":
        lm[:, INNER_LIP[1], 1] = 310.0
    else:
        ff[:] = False
    est = estimate_av_offset(lm, ff, samples, SR, ts, 25.0)
    assert est.offset_frames is None and est.raw_lag_frames is None and est.confidence is None
    assert est.reason is not None and reason in est.reason
    assert est.to_json()["offset_frames"] is None and est.to_json()["reason"] == est.reason


def test_unrelated_sound_gives_a_low_confidence() -> None:
    lm, ff, _, ts = synthetic_talking_clip(0, seed=11)
    _, _, other, _ = synthetic_talking_clip(0, seed=12)  # another 'speaker's voice
    est = estimate_av_offset(lm, ff, other, SR, ts, 25.0)
    matched = estimate_av_offset(*synthetic_talking_clip(0, seed=11)[:3], SR, ts, 25.0)
    assert matched.confidence is not None
    assert est.confidence is None or est.confidence < matched.confidence


def test_shift_audio_keeps_length_and_moves_samples() -> None:
    x = np.arange(10, dtype=np.float64)
    assert shift_audio(x, 10, 0.3).tolist() == [0, 0, 0, 0, 1, 2, 3, 4, 5, 6]
    assert shift_audio(x, 10, -0.2).tolist() == [2, 3, 4, 5, 6, 7, 8, 9, 0, 0]
    assert shift_audio(x, 10, 5.0).tolist() == [0] * 10


def test_mouth_opening_is_relative_to_face_width() -> None:
    lm = np.zeros((2, 478, 2))
    lm[:, 234, 0], lm[:, 454, 0] = 0.0, 100.0
    lm[:, INNER_LIP[1], 1] = (5.0, 10.0)
    np.testing.assert_allclose(mouth_opening(lm), [0.05, 0.10])
    assert np.isnan(mouth_opening(np.zeros((1, 478, 2)))[0])


def _read_wav(path: Path) -> np.ndarray:
    with wave.open(str(path)) as w:
        return np.frombuffer(w.readframes(w.getnframes()), np.int16).astype(np.float64) / 32768.0


@pytest.mark.slow
def test_real_clip_shifts_are_found(tmp_path: Path) -> None:
    """A real speaker (corpus clip with speech): -6/-3/+3/+6-frame shifts move the estimate by the shift
    ±1 frame (the issue's measure; scripts/av_offset_sweep.py runs it over a whole folder)."""
    from click.testing import CliRunner

    from hdtf3d.cli import main
    from hdtf3d.shards.reader import read_shard
    from tests.conftest import shared_media

    clip = shared_media("corpus/mimictalk_german_20s.mp4")
    out = tmp_path / "ds"
    res = CliRunner().invoke(main, ["track", str(clip), "-o", str(out), "--end", "10", "--no-progress"])
    assert res.exit_code == 0, res.output
    shard = read_shard(out / "frames" / f"{clip.stem}.parquet")
    samples = _read_wav(out / "audio" / f"{clip.stem}.wav")
    args = (shard.array("landmarks_px"), shard.array("face_found"))
    ts, fps = shard.array("timestamp_s"), float(shard.metadata["fps"])
    config = AvOffsetConfig()
    base = estimate_av_offset(*args, samples, SR, ts, fps, config)
    assert base.raw_lag_frames is not None and abs(base.offset_frames or 0.0) <= 3.0, base
    # what track stored: the same estimate in the footer, repeated in the manifest entry (schema 2.1)
    stored = shard.metadata["stats"]["av_offset"]
    assert {k: stored[k] for k in base.to_json()} == base.to_json()
    assert stored["flagged"] is None and stored["aligned_shift_s"] is None  # no --max-av-offset/--av-align
    import json

    entry = json.loads((out / "_manifest.json").read_text())["clips"][clip.stem]
    assert entry["sync"] == {"av_offset_frames": base.to_json()["offset_frames"],
                             "av_offset_confidence": base.to_json()["confidence"], "flagged": None}
    for shift in (-6, -3, 3, 6):
        moved = estimate_av_offset(*args, shift_audio(samples, SR, shift / fps), SR, ts, fps, config)
        assert moved.raw_lag_frames is not None
        assert abs(moved.raw_lag_frames - base.raw_lag_frames - shift) <= 1.0, (shift, moved)


def _estimate(offset: float | None, confidence: float | None) -> AvOffset:
    return AvOffset(offset, offset, confidence, 0.5, 25.0, None if offset is not None else "no sound")


@pytest.mark.parametrize(("offset", "conf", "config", "flagged", "skip", "shift"), [
    (4.0, 0.3, AvOffsetConfig(), None, False, None),  # no maximum, no --av-align: nothing done
    (4.0, 0.3, AvOffsetConfig(max_offset_frames=3), True, False, None),
    (-2.0, 0.3, AvOffsetConfig(max_offset_frames=3), False, False, None),
    (4.0, 0.3, AvOffsetConfig(max_offset_frames=3, beyond_max="skip"), True, True, None),
    (4.0, 0.05, AvOffsetConfig(max_offset_frames=3, beyond_max="skip"), None, False, None),  # not confident
    (None, None, AvOffsetConfig(max_offset_frames=3, align=True), None, False, None),  # not measured
    (5.0, 0.3, AvOffsetConfig(align=True), None, False, -0.2),  # audio 5 frames late: moved 0.2 s earlier
])
def test_decide_acts_only_on_confident_estimates(offset: float | None, conf: float | None,
                                                 config: AvOffsetConfig, flagged: bool | None, skip: bool,
                                                 shift: float | None) -> None:
    d = decide(_estimate(offset, conf), config)
    assert d.flagged is flagged and d.skip is skip
    assert (d.shift_s is None) if shift is None else d.shift_s == pytest.approx(shift)
    assert (d.note is not None) == ((offset is None or (conf or 0) < 0.1) and
                                    (config.align or config.max_offset_frames is not None))


@pytest.mark.slow
def test_track_flags_skips_and_aligns_on_a_real_clip(tmp_path: Path) -> None:
    """``--max-av-offset 0`` flags (or with ``--av-offset-action skip`` refuses) a confident estimate,
    ``--av-align`` stores the wav shifted by it and records the shift; the measurement itself is the same."""
    import json

    from click.testing import CliRunner

    from hdtf3d.cli import main
    from hdtf3d.shards.reader import read_shard
    from tests.conftest import shared_media

    clip = shared_media("corpus/mimictalk_german_20s.mp4")

    def track(out: Path, *flags: str) -> tuple[int, str]:
        res = CliRunner().invoke(main, ["track", str(clip), "-o", str(out), "--end", "8", "--no-progress",
                                        *flags])  # fmt: skip
        return res.exit_code, res.output

    plain, (code, output) = tmp_path / "plain", track(tmp_path / "plain")
    assert code == 0, output
    measured = read_shard(plain / "frames" / f"{clip.stem}.parquet").metadata["stats"]["av_offset"]
    assert measured["confidence"] >= 0.1
    assert measured["flagged"] is None and measured["aligned_shift_s"] is None
    aligned = tmp_path / "aligned"
    code, output = track(aligned, "--max-av-offset", "0", "--av-align")
    assert code == 0, output
    stored = read_shard(aligned / "frames" / f"{clip.stem}.parquet").metadata["stats"]["av_offset"]
    assert stored["offset_frames"] == measured["offset_frames"] and stored["flagged"] is True
    assert stored["aligned_shift_s"] == pytest.approx(-measured["offset_s"], abs=1e-4)
    before = _read_wav(plain / "audio" / f"{clip.stem}.wav")
    after = _read_wav(aligned / "audio" / f"{clip.stem}.wav")
    np.testing.assert_allclose(after, shift_audio(before, SR, stored["aligned_shift_s"]), atol=2.0 / 32768)
    entry = json.loads((aligned / "_manifest.json").read_text())["clips"][clip.stem]
    assert entry["sync"]["flagged"] is True
    skipped = tmp_path / "skipped"
    code, output = track(skipped, "--max-av-offset", "0", "--av-offset-action", "skip")
    assert code == 3 and "beyond --max-av-offset 0" in output and "Traceback" not in output
    assert not (skipped / "frames" / f"{clip.stem}.parquet").exists()

"""Training pairs in sync (hdtf3d.train.sync): where a clip's audio shift comes from, and that the training
windows read the audio at the shifted times while evaluation does not."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest

from hdtf3d.media.audio import Audio, load_audio
from hdtf3d.quality.av_offset import NATURAL_LEAD_S
from hdtf3d.shards.reader import Shard
from hdtf3d.train import dataset as dataset_module
from hdtf3d.train.config import DataConfig, ModelConfig
from hdtf3d.train.dataset import ShardWindows
from hdtf3d.train.features import clip_mel
from hdtf3d.train.sync import AudioShift, audio_shift
from tests.synthetic_speech import SR, synthetic_talking_clip


class _FakeShard:
    """The two things audio_shift reads of a shard: its footer and its columns."""

    def __init__(self, metadata: dict[str, Any], columns: dict[str, np.ndarray] | None = None) -> None:
        self.metadata, self.columns = metadata, columns or {}

    def array(self, name: str) -> np.ndarray:
        return self.columns[name]


def _shift(metadata: dict[str, Any], columns: dict[str, np.ndarray] | None = None,
           audio: Audio | None = None) -> AudioShift:
    silent = Audio(np.zeros(SR, np.float32), SR)
    return audio_shift(cast(Shard, _FakeShard(metadata, columns)), audio or silent)


def test_a_confident_footer_estimate_is_the_shift() -> None:
    got = _shift({"fps": 25.0, "stats": {"av_offset": {"offset_frames": 3.0, "confidence": 0.2,
                                                       "aligned_shift_s": None}}})
    assert got == AudioShift(pytest.approx(0.12), "footer", 3.0)  # audio late 3 frames: read 0.12 s later


@pytest.mark.parametrize("stored, source", [
    ({"offset_frames": 3.0, "confidence": 0.05, "aligned_shift_s": None}, "none"),  # not confident
    ({"offset_frames": None, "confidence": None, "aligned_shift_s": None, "reason": "silent"}, "none"),
    ({"offset_frames": 3.0, "confidence": 0.3, "aligned_shift_s": -0.12}, "already aligned"),  # --av-align
])
def test_no_shift_when_not_confident_or_already_aligned(stored: dict[str, Any], source: str) -> None:
    got = _shift({"fps": 25.0, "stats": {"av_offset": stored}})
    assert got.shift_s == 0.0 and got.source == source and got.offset_frames is None


def test_a_shard_without_the_footer_key_is_measured_from_its_landmarks() -> None:
    lag = 5  # the sound lags the lips by 5 frames
    lm, ff, samples, ts = synthetic_talking_clip(lag, seed=3)
    columns = {"landmarks_px": lm, "face_found": ff, "timestamp_s": ts}
    got = _shift({"fps": 25.0, "stats": {}}, columns, Audio(samples.astype(np.float32), SR))
    assert got.source == "measured" and got.offset_frames is not None
    assert abs(got.offset_frames - (lag - NATURAL_LEAD_S * 25.0)) <= 0.5  # tolerance: half a frame
    assert got.shift_s == pytest.approx(got.offset_frames / 25.0)


def test_training_windows_read_the_audio_at_the_shifted_times(shard_dir: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dataset_module, "audio_shift", lambda shard, audio: AudioShift(0.2, "footer", 5.0))
    aligned = ShardWindows(shard_dir, "train", DataConfig(window=12), align_audio=True)
    as_is = ShardWindows(shard_dir, "train", DataConfig(window=12))
    clip = aligned.clips[0]
    audio = load_audio(clip.wav_path)
    assert audio is not None
    times = aligned.clip_arrays(0)["timestamp_s"]
    want = clip_mel(audio.samples, audio.sample_rate, times + 0.2, aligned.mel_norm)
    np.testing.assert_array_equal(aligned.clip_arrays(0)["mel"], want)
    assert not np.array_equal(as_is.clip_arrays(0)["mel"], want)  # evaluation reads the audio as it is
    assert aligned.audio_shift_s(0) == 0.2 and as_is.audio_shift_s(0) == 0.0


def test_off_by_default_and_in_old_checkpoints() -> None:
    assert not ModelConfig().align_audio and not ModelConfig.paper(num_styles=2).align_audio
    old = {k: v for k, v in ModelConfig(align_audio=True).to_dict().items() if k != "align_audio"}
    assert ModelConfig.from_dict(old).align_audio is False  # a checkpoint from before trained as is

"""Training augmentations: speed perturbation keeps audio and motion aligned, frequency masking is a
seeded band of zeros, and neither changes what the checkpoint stores as the speakers' means."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.media.audio import log_mel
from hdtf3d.train.config import DataConfig, TrainConfig
from hdtf3d.train.dataset import ShardWindows
from hdtf3d.train.features import speed_grid, speed_ratio, speed_up
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.offsets import compute_offsets
from hdtf3d.train.trainer import _masked_mel

from .conftest import SEGMENT, SR, TONES_HZ, _targets, write_clip


def _peak_hz(x: np.ndarray) -> float:
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    return float(np.fft.rfftfreq(len(x), 1.0 / SR)[np.argmax(spectrum)])


def test_speed_up_scales_length_and_pitch_and_the_grid_spacing() -> None:
    tone = np.sin(2 * np.pi * 440.0 * np.arange(SR) / SR).astype(np.float32)  # 1 s of 440 Hz
    fast, slow = speed_up(tone, 1.1), speed_up(tone, 0.9)
    assert abs(len(fast) - SR / 1.1) <= 1 and abs(len(slow) - SR / 0.9) <= 1
    assert _peak_hz(fast) == pytest.approx(484.0, abs=2.0) and _peak_hz(slow) == pytest.approx(396.0, abs=2.0)
    assert speed_up(tone, 1.0) is tone
    assert speed_ratio(1.1) == (11, 10) and speed_ratio(0.95) == (19, 20)
    for bad in (0.0, -1.0, 1.03, 1.01, 1.12):  # resampled at the nearest p/q the lips would drift away
        with pytest.raises(ValueError):
            speed_ratio(bad)
    with pytest.raises(ValueError):
        speed_up(tone, 1.03)
    t = np.arange(50) / 25.0  # 2 s at 25 fps
    grid = speed_grid(t, 25.0, 1.1)
    assert np.allclose(np.diff(grid), 0.044) and grid[0] == 0.0 and grid[-1] <= t[-1] < grid[-1] + 0.044
    assert len(speed_grid(t, None, 0.9)) == len(np.arange(0.0, t[-1] + 1e-9, 0.036))  # native rate


def _tone_bin(hz: float) -> int:
    """The mel bin where a pure tone of ``hz`` peaks (the middle of a 0.5 s tone)."""
    x = 0.5 * np.sin(2 * np.pi * hz * np.arange(SR // 2) / SR)
    mel = log_mel(x, SR)
    return int(np.argmax(mel[len(mel) // 2]))


@pytest.mark.parametrize("speed", [0.9, 1.1])
def test_speed_perturbed_clips_keep_each_sound_with_its_motion(geometry: FaceGeometry, tmp_path: Path,
                                                               speed: float) -> None:
    """Every frame of a perturbed copy reads the tone (pitch times ``speed``) that belongs to its target."""
    d = tmp_path / "shards"
    write_clip(d, "spkA_000", "train", n=96, seed=4, geometry=geometry)
    ds = ShardWindows(d, "train", DataConfig(window=6, stride=1, speeds=(speed,)), fps=25.0,  # + 1 always
                      mel_norm="none", lip_ids=geometry.mouth_ids)
    assert [c.speed for c in ds.clips] == [1.0, speed] and ds.clips[1].key == f"spkA_000@{speed!r}"
    with pytest.raises(ValueError, match="not a fraction"):
        ShardWindows(d, "train", DataConfig(window=6, speeds=(1.03,)), fps=25.0)
    plain, fast = ds.clip_arrays(0), ds.clip_arrays(1)
    frames = len(speed_grid(plain["timestamp_s"], 25.0, speed))
    assert fast["mel"].shape[0] == ds.clips[1].num_frames == frames
    psi_table = _targets(len(TONES_HZ))[0]
    tone_of = np.argmin(np.abs(fast["expression"][:, None, :] - psi_table[None]).sum(-1), 1)
    frame = fast["timestamp_s"] * 25.0  # the original frame each perturbed frame shows
    inside = (frame % SEGMENT > 1.5) & (frame % SEGMENT < 4.5) & (frame < 90)  # away from tone changes
    assert inside.sum() > 20
    assert np.abs(fast["expression"][inside] - psi_table[tone_of[inside]]).max() < 1e-5
    want = np.array([_tone_bin(TONES_HZ[k] * speed) for k in tone_of[inside]])
    got = np.argmax(fast["mel"][inside, 8], axis=1)  # the window's centre mel frame
    assert np.abs(got - want).max() <= 1  # one mel bin of slack for the tone's exact centre
    # the means the checkpoint stores come from the clips' own frames only
    only_plain = ShardWindows(d, "train", DataConfig(window=6, stride=1), fps=25.0, mel_norm="none")
    stored, plain_stored = compute_offsets(ds, True), compute_offsets(only_plain, True)
    assert np.array_equal(stored.style_offsets, plain_stored.style_offsets)
    assert len(ds) > len(only_plain)


def test_frequency_mask_is_a_seeded_band_of_zeros() -> None:
    mel = torch.ones(32, 6, 16, 80)
    config = TrainConfig(seed=3, data=DataConfig(freq_mask=20))
    out = _masked_mel(mel, config, step=5)
    assert torch.equal(out, _masked_mel(mel, config, step=5))  # a pure function of (seed, step)
    assert not torch.equal(out, _masked_mel(mel, config, step=6))
    zero = (out == 0).all(dim=(1, 2))  # (B, 80): bins zeroed in every frame of the window
    assert torch.equal(zero, (out == 0).any(dim=(1, 2)))  # the same bins over all frames
    widths = zero.sum(1)
    assert int(widths.max()) <= 20 and int(widths.max()) > 0
    for row in zero:  # one contiguous band
        idx = torch.nonzero(row).flatten()
        assert len(idx) == 0 or int(idx[-1] - idx[0]) + 1 == len(idx)
    assert _masked_mel(mel, TrainConfig(), step=5) is mel  # off by default


def test_cli_speeds_option_is_checked(tmp_path: Path) -> None:
    runner = CliRunner()
    for bad in ("fast", "0.1", "", "1.03"):  # 1.03: no p/q with q <= 20, audio and motion would drift
        r = runner.invoke(main, ["train", str(tmp_path), "--out", str(tmp_path / "run"), "--speeds", bad])
        assert r.exit_code == 2 and "--speeds" in r.output

"""Audio: resampling to 16 kHz mono, trimming, log-mel features, mel windows, WAV bytes."""

from __future__ import annotations

import io
import wave
from pathlib import Path

import numpy as np
import pytest

from hdtf3d.errors import MediaError
from hdtf3d.media.audio import (
    MEL,
    load_audio,
    log_mel,
    mel_windows,
    slaney_mel_filterbank,
    stft_magnitude,
    wav_bytes,
)
from hdtf3d.media.decode import TruncatedMediaError
from tests.conftest import shared_media


def peak_hz(x: np.ndarray, rate: int) -> float:
    """Frequency of the largest FFT bin of (S,) samples (Hann window, zero-padded to 1 Hz bins)."""
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x)), n=rate))
    return float(np.argmax(spec))


def middle(x: np.ndarray, margin: int = 1600) -> np.ndarray:
    return x[margin:-margin]


@pytest.mark.parametrize(
    ("name", "rate", "codec", "fmt", "channels", "amp_tol"),
    [
        ("s24_48k_stereo.wav", 48000, "pcm_s24le", "s32", 2, 0.005),  # 24-bit in an s32 container
        ("f32_48k_mono.wav", 48000, "pcm_f32le", "flt", 1, 0.005),
        ("s16_16k_mono.wav", 16000, "pcm_s16le", "s16", 1, 0.005),
        ("aac_44k_stereo.mp4", 44100, "aac", "fltp", 2, 0.03),
    ],
)
def test_resample_keeps_frequency_and_amplitude(make_audio, synth, name: str, rate: int, codec: str,
                                                fmt: str, channels: int, amp_tol: float) -> None:
    tone = synth.sine(rate, 1.0, freq=1000.0, amp=0.5)
    audio = load_audio(make_audio(name, np.stack([tone] * channels), rate, codec, fmt))
    assert audio is not None and audio.sample_rate == 16000
    y = audio.samples
    assert y.dtype == np.float32 and y.ndim == 1
    assert abs(len(y) - 16000) <= (1200 if codec == "aac" else 1)  # AAC pads its last frame
    body = middle(y[:16000])
    assert abs(peak_hz(body, 16000) - 1000.0) <= 5.0
    rms = float(np.sqrt(np.mean(body.astype(np.float64) ** 2)))
    assert rms == pytest.approx(0.5 / np.sqrt(2), rel=amp_tol)


def test_stereo_downmix_is_channel_mean(make_audio, synth) -> None:
    tone = synth.sine(48000, 0.5, amp=0.5)
    audio = load_audio(make_audio("left_only.wav", np.stack([tone, 0 * tone]), 48000, "pcm_s16le", "s16"))
    assert audio is not None
    rms = float(np.sqrt(np.mean(middle(audio.samples).astype(np.float64) ** 2)))
    assert rms == pytest.approx(0.25 / np.sqrt(2), rel=0.005)


def test_trim_is_sample_aligned(make_audio) -> None:
    x = np.zeros((1, 48000))
    x[0, 24000] = 0.9  # impulse at 0.5 s
    path = make_audio("impulse.wav", x, 48000, "pcm_s16le", "s16")
    full = load_audio(path)
    assert full is not None and int(np.argmax(np.abs(full.samples))) == 8000
    part = load_audio(path, start_s=0.3, end_s=0.8)
    assert part is not None and len(part.samples) == 8000
    assert int(np.argmax(np.abs(part.samples))) == 3200  # (0.5 - 0.3) s at 16 kHz


def test_video_audio_interval_and_missing_audio(cfr_clip: Path, vfr_clip: Path) -> None:
    audio = load_audio(cfr_clip, start_s=0.4, end_s=1.0)
    assert audio is not None and len(audio.samples) == round(0.6 * 16000)
    assert abs(peak_hz(audio.samples, 16000) - 1000.0) <= 5.0
    assert load_audio(vfr_clip) is None


def test_silent_audio_is_valid(make_audio) -> None:
    audio = load_audio(make_audio("silence.wav", np.zeros((2, 44100)), 44100, "pcm_s16le", "s16"))
    assert audio is not None and abs(len(audio.samples) - 16000) <= 1
    assert np.all(audio.samples == 0)
    mel = log_mel(audio.samples)
    assert np.all(mel == -MEL.max_abs_value)


def test_unreadable_audio(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mp4"
    bad.write_text("not media\n" * 20)
    with pytest.raises(MediaError, match="cannot open"):
        load_audio(bad)
    with pytest.raises(MediaError, match="does not exist"):
        load_audio(tmp_path / "missing.wav")


def test_log_mel_shape_rate_and_centring() -> None:
    for seconds in (1.0, 2.5):
        n = int(16000 * seconds)
        assert log_mel(np.zeros(n, np.float32)).shape == (1 + n // 200, 80)  # 80 frames/s
    x = np.zeros(16000)
    x[8000] = 1.0  # click at 0.5 s -> centred frame 40 carries it
    mel = log_mel(x)
    assert int(np.argmax(mel.sum(axis=1))) == 40
    assert mel.dtype == np.float32 and mel.min() >= -4.0 and mel.max() <= 4.0


def test_log_mel_tone_band_and_db_scale(synth) -> None:
    centres = _slaney_edges(55.0, 7600.0, 80)[1:-1]
    loud, quiet = log_mel(synth.sine(16000, 1.0, amp=0.5)), log_mel(synth.sine(16000, 1.0, amp=0.05))
    band = int(np.argmax(loud[20:60].mean(axis=0)))
    assert band == int(np.argmin(np.abs(centres - 1000.0)))
    # 20 dB quieter -> 20 * 8 / 100 = 1.6 lower in the normalised [-4, 4] scale
    assert loud[20:60, band].mean() - quiet[20:60, band].mean() == pytest.approx(1.6, abs=0.01)


def _slaney_edges(fmin: float, fmax: float, n_mels: int) -> np.ndarray:
    """Band edges on the Slaney scale: linear 3 Hz/mel... 15 mel at 1 kHz, x6.4 per 27 mel above."""
    def to_mel(f: float) -> float:
        return f / (200 / 3) if f < 1000 else 15 + np.log(f / 1000) * 27 / np.log(6.4)

    mels = np.linspace(to_mel(fmin), to_mel(fmax), n_mels + 2)
    return np.where(mels < 15, mels * 200 / 3, 1000 * np.exp((mels - 15) * np.log(6.4) / 27))


def test_mel_filterbank_partition_and_area() -> None:
    fb = slaney_mel_filterbank(16000, 800, 80, 55.0, 7600.0)
    assert fb.shape == (80, 401) and fb.min() >= 0
    edges = _slaney_edges(55.0, 7600.0, 80)
    freqs = np.fft.rfftfreq(800, 1 / 16000)
    triangles = fb * ((edges[2:] - edges[:-2]) / 2)[:, None]  # undo area normalisation: unit peaks
    inner = (freqs >= edges[1]) & (freqs <= edges[-2])
    np.testing.assert_allclose(triangles.sum(axis=0)[inner], 1.0, atol=1e-9)  # neighbours sum to 1
    assert np.all(triangles.sum(axis=0)[(freqs < edges[0]) | (freqs > edges[-1])] == 0)
    wide = (edges[2:] - edges[:-2]) > 200  # >= 10 FFT bins: the sampled area is ~1 / bin width
    np.testing.assert_allclose(fb[wide].sum(axis=1) * 20.0, 1.0, rtol=0.01)


def test_stft_matches_scipy() -> None:
    import scipy.signal

    x = np.random.default_rng(0).standard_normal(8123)
    _, _, z = scipy.signal.stft(x, window="hann", nperseg=800, noverlap=600, boundary="even", padded=False)
    ref = np.abs(z).T * scipy.signal.get_window("hann", 800).sum()  # scipy scales by 1 / sum(window)
    mine = stft_magnitude(x, 800, 200)
    assert mine.shape == (1 + len(x) // 200, 401) == ref.shape
    np.testing.assert_allclose(mine, ref, atol=1e-9)


def test_against_librosa_if_installed(synth) -> None:
    librosa = pytest.importorskip("librosa")
    ref_fb = librosa.filters.mel(sr=16000, n_fft=800, n_mels=80, fmin=55, fmax=7600)
    np.testing.assert_allclose(slaney_mel_filterbank(16000, 800, 80, 55.0, 7600.0), ref_fb, atol=1e-6)
    x = synth.sine(16000, 0.5, freq=440.0)
    ref = np.abs(librosa.stft(x, n_fft=800, hop_length=200, win_length=800, center=True, pad_mode="reflect"))
    np.testing.assert_allclose(stft_magnitude(x, 800, 200), ref.T, rtol=1e-4, atol=1e-4)


def test_mel_windows_alignment_and_padding() -> None:
    mel = np.repeat(np.arange(100, dtype=np.float32)[:, None], 80, axis=1)  # row m holds m
    win = mel_windows(mel, np.array([0.0, 0.5, 1.2375]))
    assert win.shape == (3, 16, 80) and win.dtype == np.float32
    np.testing.assert_array_equal(win[0, :, 0], [0] * 9 + list(range(1, 8)))  # edge repeats frame 0
    np.testing.assert_array_equal(win[1, :, 0], np.arange(32, 48))  # round(0.5*80) - 8 = 32
    np.testing.assert_array_equal(win[2, :, 0], [91 + j if 91 + j < 100 else 99 for j in range(16)])


def test_wav_bytes_round_trip() -> None:
    x = np.array([0.0, 0.5, -0.5, 2.0, -2.0], dtype=np.float32)
    with wave.open(io.BytesIO(wav_bytes(x, 16000)), "rb") as w:
        assert (w.getnchannels(), w.getsampwidth(), w.getframerate(), w.getnframes()) == (1, 2, 16000, 5)
        pcm = np.frombuffer(w.readframes(5), dtype="<i2")
    np.testing.assert_array_equal(pcm, [0, 16384, -16384, 32767, -32767])


def test_demo_clip_audio_and_windows() -> None:
    path = shared_media("hdtf_RD_Radio34_000.mp4")
    audio = load_audio(path)
    assert audio is not None and audio.duration_s == pytest.approx(8.0, abs=0.05)
    assert 0.01 < float(np.abs(audio.samples).max()) <= 1.0  # speech, not silence
    mel = log_mel(audio.samples)
    assert mel.shape == (641, 80)
    windows = mel_windows(mel, np.arange(200) / 25)
    assert windows.shape == (200, 16, 80) and np.isfinite(windows).all()


def test_truncated_audio(tmp_path: Path, make_video, synth) -> None:
    rng = np.random.default_rng(1)
    noise = [rng.integers(0, 256, (synth.height, synth.width, 3), dtype=np.uint8) for _ in range(50)]
    tone = synth.sine(44100, 2.0)
    clip = make_video("av_faststart.mp4", noise, audio=(np.stack([tone, tone]), 44100), faststart=True)
    data = clip.read_bytes()
    cut = tmp_path / "av_truncated.mp4"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(TruncatedMediaError) as err:
        load_audio(cut)
    partial = load_audio(cut, allow_truncated=True)
    assert partial is not None and 0 < len(partial.samples) < 2 * 16000
    assert err.value.frames_decoded == len(partial.samples)


def test_corrupt_audio_packet_is_skipped_as_silence_in_place(make_audio, synth) -> None:
    """A packet the decoder rejects: the rest still decodes and keeps its time (silence in the gap)."""
    import av

    tone = synth.sine(16000, 1.0, freq=1000.0, amp=0.5)
    path = make_audio("aac_bad_packet.mp4", np.stack([tone]), 16000, "aac", "fltp")
    with av.open(str(path)) as c:
        where = [(p.pos, p.size) for p in c.demux(audio=0) if p.size]
    data = bytearray(path.read_bytes())
    pos, size = where[6]
    data[pos : pos + size] = b"\xff" * size
    bad = path.with_name("aac_bad_packet_x.mp4")
    bad.write_bytes(bytes(data))
    clean, broken = load_audio(path), load_audio(bad)
    assert clean is not None and broken is not None
    assert clean.skipped_packets == 0 and broken.skipped_packets >= 1
    assert abs(len(broken.samples) - len(clean.samples)) <= 1024  # nothing after the gap moved
    tail = slice(12000, 15000)  # well after the bad packet (~0.4 s): the same samples as the clean file
    np.testing.assert_allclose(broken.samples[tail], clean.samples[tail], atol=0.02)

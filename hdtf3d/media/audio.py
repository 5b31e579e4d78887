"""Audio: 16 kHz mono extraction, Wav2Lip-style log-mel features, per-video-frame mel windows, WAV bytes.

Audio features (paper §3.2, "follows Wav2Lip"): we reproduce Wav2Lip's ``audio.melspectrogram`` with its
``hparams`` so the trainer sees the features the audio encoder design was made for:

* pre-emphasis 0.97; STFT with n_fft = win = 800 (50 ms), hop 200 (12.5 ms → 80 mel frames/s at
  16 kHz), periodic Hann window, centred frames (signal reflect-padded by n_fft/2 on both sides);
* magnitude (not power) spectrum → 80 Slaney-style mel bands (librosa's default: Slaney mel scale,
  area-normalised triangles) between fmin 55 Hz and fmax 7600 Hz;
* ``20·log10(max(1e-5, mel)) − ref_level_db (20)``, then mapped linearly from [min_level_db (−100), 0]
  dB to [−4, 4] and clipped ("symmetric" normalisation, max_abs_value 4).

Mel frame ``m`` is centred at ``m / 80`` s. :func:`mel_windows` gives each video frame at time ``t``
the 16 frames ``round(80·t) − 8 … round(80·t) + 7``: their centres span ``t − 0.1 s … t + 0.0875 s``, so
the 0.2 s window is centred on ``t`` to within half a mel hop (the middle of the window sits at
``t − 6.25 ms`` ± rounding); indices outside the spectrogram repeat its first/last frame.
"""

from __future__ import annotations

import io
import wave
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import av.audio.stream
import numpy as np

from hdtf3d.errors import MediaError
from hdtf3d.media.decode import TruncatedMediaError, open_media
from hdtf3d.media.packets import DecodeStats, ReadError, decode_skipping_bad_packets, one_line_reason


@dataclass(frozen=True)
class Audio:
    """Mono audio of a clip: samples (S,) float32 in [-1, 1]; sample k is at k / sample_rate s."""

    samples: np.ndarray
    sample_rate: int
    skipped_packets: int = 0  #: audio packets the decoder rejected; their time span is silence

    @property
    def duration_s(self) -> float:
        return len(self.samples) / self.sample_rate


@dataclass(frozen=True)
class MelConfig:
    """Log-mel parameters (Wav2Lip hparams; see the module doc)."""

    sample_rate: int = 16000  #: expected input sample rate (Hz)
    n_fft: int = 800  #: FFT size = window length (samples)
    hop: int = 200  #: hop between frames (samples): 80 frames/s at 16 kHz
    n_mels: int = 80  #: mel bands
    fmin: float = 55.0  #: lowest mel band edge (Hz)
    fmax: float = 7600.0  #: highest mel band edge (Hz)
    preemphasis: float = 0.97  #: y[n] = x[n] − k·x[n−1] before the STFT (0 disables)
    ref_level_db: float = 20.0  #: subtracted from the dB spectrogram
    min_level_db: float = -100.0  #: dB mapped to −max_abs_value
    max_abs_value: float = 4.0  #: output range [−max_abs_value, max_abs_value]


MEL = MelConfig()
MEL_FRAMES_PER_S = MEL.sample_rate / MEL.hop  # 80.0


def load_audio(
    path: str | Path,
    start_s: float | None = None,
    end_s: float | None = None,
    sample_rate: int = 16000,
    allow_truncated: bool = False,
) -> Audio | None:
    """Decode the first audio stream of a file to mono float32 at ``sample_rate``; None without audio.

    Resampling uses libswresample (PyAV's AudioResampler) with the channel layout kept; mono is the mean
    of the channels (so identical channels keep their amplitude). Any sample format (s16, s32 incl.
    24-bit, flt, fltp) and rate. The returned samples start at the clip origin used by
    :func:`hdtf3d.media.decode.iter_frame_batches` (``start_s``, else the video stream's start time, else
    the audio's), zero-padded if the audio starts later, and stop at ``end_s`` or the end of the audio
    (which may come before the end of the video). Silent audio is valid.

    Raises MediaError if the file cannot be read or the interval has no audio. A truncated stream (a
    decode error part-way, or the audio ending > 0.1 s before the end its header announces) raises
    TruncatedMediaError (``frames_decoded`` = output samples) unless ``allow_truncated``, which returns
    the audio decoded up to the failure (use it for clips whose video was also truncated).
    """
    p = Path(path)
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise MediaError(p, f"empty interval: end_s={end_s} <= start_s={start_s}")
    decoded = _decode_file(p, start_s, end_s, sample_rate, seek=start_s is not None)
    if decoded is None:
        return None
    if start_s is not None and decoded.first_s is not None and decoded.first_s > decoded.origin_s + 1e-3:
        decoded = _decode_file(p, start_s, end_s, sample_rate, seek=False)  # seek overshot: from the top
        assert decoded is not None
    if decoded.first_s is None:
        raise MediaError(p, f"audio stream has no decodable samples{_suffix(decoded.error)}")
    offset = int(round((decoded.origin_s - decoded.first_s) * sample_rate))
    if offset >= 0:
        samples = decoded.samples[offset:]
    else:
        samples = np.concatenate([np.zeros(-offset, np.float32), decoded.samples])
    if end_s is not None:
        samples = samples[: max(0, int(round((end_s - decoded.origin_s) * sample_rate)))]
    if samples.size == 0:
        raise MediaError(p, "no audio samples in the requested interval")
    problem = _truncation(decoded, end_s, sample_rate)
    if problem is not None and not allow_truncated:
        raise TruncatedMediaError(p, problem, int(samples.size))
    return Audio(np.ascontiguousarray(samples, dtype=np.float32), sample_rate, decoded.skipped_packets)


def _suffix(error: str | None) -> str:
    return f" ({error})" if error else ""


@dataclass(frozen=True)
class _Decoded:
    """Raw decode result: samples (S,) float32 mono starting at first_s (absolute seconds)."""

    origin_s: float  # absolute time of the clip origin
    first_s: float | None  # absolute time of samples[0]; None when nothing decoded
    samples: np.ndarray
    header_end_s: float | None  # end of the audio stream according to the container header
    error: str | None  # mid-stream read error, if any
    skipped_packets: int  # packets the decoder rejected (their time is silence)


def _truncation(decoded: _Decoded, end_s: float | None, sample_rate: int) -> str | None:
    """Why the decoded audio counts as truncated, or None."""
    if decoded.error is not None:
        return f"audio read error: {decoded.error}"
    assert decoded.first_s is not None
    expected = decoded.header_end_s
    if expected is None:
        return None
    if end_s is not None:
        expected = min(expected, end_s)
    got = decoded.first_s + len(decoded.samples) / sample_rate
    if got < expected - 0.1:
        return f"audio stream ends at {got:.3f} s but its header says {expected:.3f} s (file truncated?)"
    return None


def _decode_file(path: Path, start_s: float | None, end_s: float | None, sample_rate: int,
                 seek: bool) -> _Decoded | None:
    container = open_media(path)
    try:
        if not container.streams.audio:
            return None
        stream = container.streams.audio[0]
        origin = _origin_s(container, stream, start_s)
        if seek and start_s is not None:
            try:
                container.seek(int(start_s * av.time_base), backward=True, any_frame=False)
            except av.FFmpegError as exc:
                raise MediaError(path, f"cannot seek audio to {start_s} s: {one_line_reason(exc)}") from exc
        first_s, samples, error, skipped = _decode_resampled(container, stream, sample_rate, end_s)
        header_end = None
        if stream.duration is not None and stream.time_base is not None:
            header_end = float((int(stream.start_time or 0) + int(stream.duration)) * stream.time_base)
        return _Decoded(origin, first_s, samples, header_end, error, skipped)
    finally:
        container.close()


def _origin_s(container: av.container.InputContainer, stream: av.audio.stream.AudioStream,
              start_s: float | None) -> float:
    if start_s is not None:
        return start_s
    for s in (*container.streams.video[:1], stream):
        if s.start_time is not None and s.time_base is not None:
            return float(s.start_time * s.time_base)
    return 0.0


def _decode_resampled(
    container: av.container.InputContainer,
    stream: av.audio.stream.AudioStream,
    sample_rate: int,
    end_s: float | None,
) -> tuple[float | None, np.ndarray, str | None, int]:
    """Decode + resample until end_s (+0.1 s) or EOF, skipping packets the decoder rejects.

    A gap in the frames' timestamps (a skipped packet) is filled with silence, so every later sample
    keeps its time. Returns (absolute time of the first output sample, (S,) float32 mono, read error or
    None, number of skipped packets).
    """
    resampler: av.AudioResampler | None = None
    chunks: list[np.ndarray] = []
    first_s: float | None = None
    produced = 0
    error: str | None = None
    stats = DecodeStats()
    skips_seen = 0

    def take(frames: list[av.AudioFrame]) -> None:
        nonlocal produced
        for out in frames:
            planar = out.to_ndarray()  # (C, n) float32 (format fltp)
            chunks.append(planar.mean(axis=0, dtype=np.float32) if planar.shape[0] > 1 else planar[0])
            produced += planar.shape[1]

    try:
        for frame in decode_skipping_bad_packets(container, stream, stats):
            tb = frame.time_base or Fraction(1, frame.sample_rate)
            t = float(frame.pts * tb) if frame.pts is not None else None
            if first_s is None:
                first_s = t if t is not None else 0.0
            elif t is not None and stats.skipped_packets > skips_seen and resampler is not None:
                skips_seen = stats.skipped_packets
                take(resampler.resample(None))  # flush, so the silence lands exactly before this frame
                resampler = None
                gap = int(round((t - first_s) * sample_rate)) - produced
                if gap > 0:
                    chunks.append(np.zeros(gap, np.float32))
                    produced += gap
            if resampler is None:
                resampler = av.AudioResampler(format="fltp", layout=frame.layout, rate=sample_rate)
            take(resampler.resample(frame))
            if end_s is not None and first_s + produced / sample_rate > end_s + 0.1:
                break
    except ReadError as exc:
        error = str(exc)
    if resampler is not None:
        take(resampler.resample(None))
    samples = np.concatenate(chunks) if chunks else np.zeros(0, np.float32)
    return first_s, samples, error, stats.skipped_packets


def slaney_mel_filterbank(sample_rate: int, n_fft: int, n_mels: int, fmin: float, fmax: float) -> np.ndarray:
    """Triangular mel filters on the Slaney mel scale, area-normalised (librosa's default, htk=False).

    Returns (n_mels, n_fft // 2 + 1) float64 weights applied to rfft magnitudes.
    """
    f_sp = 200.0 / 3.0
    min_log_hz = 1000.0
    min_log_mel = min_log_hz / f_sp
    logstep = np.log(6.4) / 27.0

    def hz_to_mel(hz: np.ndarray) -> np.ndarray:
        hz = np.asarray(hz, dtype=np.float64)
        lin = hz / f_sp
        log = min_log_mel + np.log(np.maximum(hz, 1e-12) / min_log_hz) / logstep
        return np.where(hz >= min_log_hz, log, lin)

    def mel_to_hz(mel: np.ndarray) -> np.ndarray:
        return np.where(mel >= min_log_mel, min_log_hz * np.exp(logstep * (mel - min_log_mel)), f_sp * mel)

    fft_freqs = np.fft.rfftfreq(n_fft, 1.0 / sample_rate)
    edges = mel_to_hz(np.linspace(hz_to_mel(np.array(fmin)), hz_to_mel(np.array(fmax)), n_mels + 2))
    widths = np.diff(edges)  # (n_mels + 1,)
    ramps = edges[:, None] - fft_freqs[None, :]  # (n_mels + 2, F)
    lower = -ramps[:-2] / widths[:-1, None]
    upper = ramps[2:] / widths[1:, None]
    weights = np.maximum(0.0, np.minimum(lower, upper))
    return weights * (2.0 / (edges[2:] - edges[:-2]))[:, None]


def stft_magnitude(samples: np.ndarray, n_fft: int, hop: int, chunk_frames: int = 4096) -> np.ndarray:
    """|STFT| with centred frames (reflect padding) and a periodic Hann window.

    samples: (S,) float. Returns (1 + S // hop, n_fft // 2 + 1) float64.
    """
    x = np.asarray(samples, dtype=np.float64)
    pad = n_fft // 2
    x = np.pad(x, pad, mode="reflect" if x.size > pad else "constant")
    window = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n_fft) / n_fft)
    frames = np.lib.stride_tricks.sliding_window_view(x, n_fft)[::hop]  # (M, n_fft) view, no copy
    out = np.empty((frames.shape[0], n_fft // 2 + 1), dtype=np.float64)
    for i in range(0, frames.shape[0], chunk_frames):
        out[i : i + chunk_frames] = np.abs(np.fft.rfft(frames[i : i + chunk_frames] * window, axis=1))
    return out


_FILTERBANKS: dict[tuple[int, int, int, float, float], np.ndarray] = {}


def log_mel(samples: np.ndarray, sample_rate: int = 16000, config: MelConfig = MEL) -> np.ndarray:
    """Wav2Lip-style normalised log-mel spectrogram.

    samples: (S,) float mono at ``sample_rate`` (must equal ``config.sample_rate``).
    Returns (M, n_mels) float32 in [−4, 4], M = 1 + S // hop (80 frames/s at 16 kHz).
    """
    if sample_rate != config.sample_rate:
        raise ValueError(f"log_mel expects {config.sample_rate} Hz audio, got {sample_rate} Hz")
    x = np.asarray(samples, dtype=np.float64).reshape(-1)
    if x.size == 0:
        raise ValueError("log_mel needs at least one sample")
    if config.preemphasis:
        x = np.concatenate([x[:1], x[1:] - config.preemphasis * x[:-1]])
    key = (config.sample_rate, config.n_fft, config.n_mels, config.fmin, config.fmax)
    if key not in _FILTERBANKS:
        _FILTERBANKS[key] = slaney_mel_filterbank(*key[:3], config.fmin, config.fmax)
    mel = stft_magnitude(x, config.n_fft, config.hop) @ _FILTERBANKS[key].T
    db = 20.0 * np.log10(np.maximum(1e-5, mel)) - config.ref_level_db
    m = config.max_abs_value
    norm = 2.0 * m * (db - config.min_level_db) / (-config.min_level_db) - m
    return np.clip(norm, -m, m).astype(np.float32)


def mel_windows(mel: np.ndarray, timestamps_s: np.ndarray, window: int = 16,
                frames_per_s: float = MEL_FRAMES_PER_S) -> np.ndarray:
    """Per-video-frame mel windows, centred on each frame's timestamp, edge-padded.

    mel: (M, 80) from :func:`log_mel`; timestamps_s: (N,) seconds on the audio's timeline.
    Returns (N, window, 80) float32; row j of window i is mel frame ``round(t_i·80) − window//2 + j``
    clipped to [0, M − 1].
    """
    mel = np.asarray(mel)
    if mel.ndim != 2 or mel.shape[0] == 0:
        raise ValueError(f"mel must be (M, n_mels) with M >= 1, got {mel.shape}")
    t = np.asarray(timestamps_s, dtype=np.float64).reshape(-1)
    start = np.rint(t * frames_per_s).astype(np.int64) - window // 2
    idx = np.clip(start[:, None] + np.arange(window, dtype=np.int64)[None, :], 0, mel.shape[0] - 1)
    return mel[idx].astype(np.float32, copy=False)


def fit_to_duration(audio: Audio, duration_s: float) -> tuple[Audio, dict[str, int]]:
    """Trim or zero-pad ``audio`` at its end to ``round(duration_s × sample_rate)`` samples.

    Used to make a clip's wav cover exactly its frames (AAC end padding, or an audio stream longer or
    shorter than the video). Returns the fitted audio and what was done:
    ``{"source_num_samples": S, "trimmed_samples": t, "padded_samples": p}`` (t, p >= 0, one is 0).
    """
    target = max(0, int(round(duration_s * audio.sample_rate)))
    have = int(audio.samples.shape[0])
    if have >= target:
        samples = audio.samples[:target]
    else:
        samples = np.concatenate([audio.samples, np.zeros(target - have, np.float32)])
    fitted = Audio(np.ascontiguousarray(samples), audio.sample_rate, audio.skipped_packets)
    return fitted, {
        "source_num_samples": have,
        "trimmed_samples": max(0, have - target),
        "padded_samples": max(0, target - have),
    }


def wav_bytes(samples: np.ndarray, sample_rate: int) -> bytes:
    """16-bit PCM mono WAV file contents. samples: (S,) float in [−1, 1] (clipped)."""
    x = np.clip(np.asarray(samples, dtype=np.float64).reshape(-1), -1.0, 1.0)
    pcm = np.rint(x * 32767.0).astype("<i2")
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(int(sample_rate))
        w.writeframes(pcm.tobytes())
    return buf.getvalue()

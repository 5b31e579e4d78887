"""The trainer's time base and audio features: one model frame rate, clips resampled onto it.

- :func:`model_grid`: the frame times of a clip at the model's rate (HDTF's 25 fps): ``t0 + k / fps``
  over the clip's span. A clip already at that rate keeps its own frames (no resampling, exact values).
- :func:`resample_rows`: per-frame values (N, ...) at the clip's timestamps -> values at other times by
  linear interpolation between the two neighbouring frames (NaN when either is NaN); flags are true
  only when both neighbours are (:func:`resample_flags`). Rotation vectors are interpolated linearly too:
  neighbouring frames are 33-40 ms apart, where the difference to a slerp is far below the fit's noise.
- :func:`clip_mel`: the clip's Wav2Lip log-mel spectrogram, normalised per clip when the model says so
  (``mel_norm = "clip"``: each mel bin minus its mean over the clip, divided by the clip's overall
  standard deviation; "cepstral mean normalisation" on log-mel). That removes the recording's channel
  (microphone, room, codec, level), which differs far more between speakers of a small corpus than
  between clips the network could learn from, and it makes gain augmentation unnecessary.
  ``"none"`` keeps Wav2Lip's raw [-4, 4] features (the paper preset).
- :func:`speed_grid` and :func:`speed_up`: speed perturbation (Ko et al., "Audio augmentation for speech
  recognition", 2015), a training augmentation: the clip played ``speed`` times faster, audio resampled
  (tempo and pitch scaled together) and the motion read on a grid spaced ``speed / fps`` in the clip's
  time, so the lips keep moving with their sounds.
"""

from __future__ import annotations

import numpy as np

from hdtf3d.media.audio import log_mel, mel_windows

MEL_NORMS = ("clip", "none")


def model_grid(timestamps: np.ndarray, fps: float | None) -> np.ndarray | None:
    """Clip timestamps (N,) s -> the model-rate frame times (M,), or None when the clip is at that rate
    already (or ``fps`` is None: native frames)."""
    t = np.asarray(timestamps, np.float64)
    if fps is None or len(t) < 2:
        return None
    step = float(np.median(np.diff(t)))
    if abs(step - 1.0 / fps) < 1e-4:
        return None
    count = int(np.floor((t[-1] - t[0]) * fps + 1e-6)) + 1
    return t[0] + np.arange(count, dtype=np.float64) / fps


def speed_grid(timestamps: np.ndarray, fps: float | None, speed: float) -> np.ndarray:
    """Clip timestamps (N,) s -> the clip times (M,) of a ``speed``-times faster clip's frames at ``fps``
    (None: the clip's own rate): ``t0 + k * speed / fps`` over the clip's span."""
    t = np.asarray(timestamps, np.float64)
    rate = fps if fps is not None else 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else 25.0
    step = speed / rate
    count = int(np.floor((t[-1] - t[0]) / step + 1e-6)) + 1
    return t[0] + np.arange(count, dtype=np.float64) * step


MAX_SPEED_DENOMINATOR = 20  #: a speed is a fraction p/q with q <= 20 (polyphase resampling by q/p)


def speed_ratio(speed: float) -> tuple[int, int]:
    """A speed -> (p, q) with p / q == speed exactly (to 1e-9), q <= :data:`MAX_SPEED_DENOMINATOR`;
    ValueError otherwise (the audio is resampled by q/p and the motion grid spaced by ``speed``: they
    must be the same number, or sound and lips drift apart over the clip)."""
    from fractions import Fraction

    if not speed > 0:
        raise ValueError(f"speed must be positive, not {speed}")
    ratio = Fraction(speed).limit_denominator(MAX_SPEED_DENOMINATOR)
    if abs(float(ratio) - speed) > 1e-9:
        raise ValueError(f"speed {speed:g} is not a fraction p/q with q <= {MAX_SPEED_DENOMINATOR} "
                         f"(the nearest is {float(ratio):g}): use e.g. 0.9, 0.95, 1.05, 1.1")
    return ratio.numerator, ratio.denominator


def speed_up(samples: np.ndarray, speed: float) -> np.ndarray:
    """Audio (S,) -> (about S / speed,) at the same sample rate, played ``speed`` times faster
    (polyphase resampling by q/p, anti-aliased; ``speed`` = p/q, see :func:`speed_ratio`)."""
    if speed == 1.0:
        return samples
    p, q = speed_ratio(speed)
    from scipy.signal import resample_poly

    out = resample_poly(np.asarray(samples, np.float64), q, p)
    return out.astype(np.float32)


def _neighbours(times: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lower index (M,), weight of the upper neighbour (M,)) of each query time."""
    t = np.asarray(times, np.float64)
    i = np.clip(np.searchsorted(t, query, side="right") - 1, 0, max(0, len(t) - 2))
    gap = np.where(len(t) > 1, t[np.minimum(i + 1, len(t) - 1)] - t[i], 1.0)
    w = np.clip((query - t[i]) / np.where(gap > 0, gap, 1.0), 0.0, 1.0)
    return i, w


def resample_rows(times: np.ndarray, values: np.ndarray, query: np.ndarray) -> np.ndarray:
    """values (N, ...) at ``times`` (N,) -> (M, ...) at ``query`` (M,), linear, same dtype."""
    v = np.asarray(values)
    if len(v) == 1:
        return np.repeat(v, len(query), axis=0)
    i, w = _neighbours(times, query)
    w = w.reshape(-1, *([1] * (v.ndim - 1)))
    lo, hi = v[i].astype(np.float64), v[np.minimum(i + 1, len(v) - 1)].astype(np.float64)
    out = np.where(w == 0, lo, np.where(w == 1, hi, (1 - w) * lo + w * hi))
    return out.astype(v.dtype)


def resample_flags(times: np.ndarray, flags: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Bool flags (N,) -> (M,): true where every neighbour that carries weight is true."""
    f = np.asarray(flags, bool)
    if len(f) == 1:
        return np.repeat(f, len(query))
    i, w = _neighbours(times, query)
    hi = f[np.minimum(i + 1, len(f) - 1)]
    return np.where(w == 0, f[i], np.where(w == 1, hi, f[i] & hi))


def normalise_mel(mel: np.ndarray, mode: str) -> np.ndarray:
    """Log-mel (M, 80) -> the model's features (M, 80) float32 (see the module doc for ``mode``)."""
    if mode not in MEL_NORMS:
        raise ValueError(f"unknown mel normalisation {mode!r} (one of {MEL_NORMS})")
    x = np.asarray(mel, np.float32)
    if mode == "none":
        return x
    centred = x - x.mean(0, keepdims=True)
    return (centred / (float(centred.std()) + 1e-3)).astype(np.float32)


def clip_mel(samples: np.ndarray, sample_rate: int, times: np.ndarray, mode: str,
             window: int = 16) -> np.ndarray:
    """Audio (S,) -> the (N, window, 80) features of the frames at ``times`` (N,) s."""
    mel = normalise_mel(log_mel(samples, sample_rate), mode)
    return mel_windows(mel, times, window=window).astype(np.float32)

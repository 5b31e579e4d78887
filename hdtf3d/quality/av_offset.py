"""Audio-video offset of a clip, from the tracked lips and the soundtrack.

Web video often carries its audio a few frames early or late (re-encodes, live streams, bad muxing); a
model trained on such pairs learns the shift. This estimates the lag per clip, in video frames.

Method (a per-clip, cross-validated audio -> lips regression scanned over lags):

1. **Lips**: the inner-lip opening (MediaPipe 13-14) over the face width (234-454) per frame; frames
   without a face are interpolated for filtering and left out of every score.
2. **Sound**: log mel energies (16 and 24 Slaney bands, 80-7600 Hz) from |STFT| windows of 64 and 128 ms
   centred on each frame's display interval, i.e. at ``t + 0.5 / fps``.
3. Both are high-passed (minus a centred moving average of ``highpass_s``, so that slow drifts of head
   pose and loudness do not count; syllable-rate motion, 2-8 Hz, stays) and standardised.
4. For every lag ``k`` in ``±max_lag_frames`` a ridge regression predicts the opening at frame ``t`` from
   the sound at frames ``t + k - c … t + k + c`` (``c = context_frames``), fitted on one half of the clip
   and scored (Pearson r) on the other, both ways (2-fold). Every lag is scored on the same frames.
   Cross-validation keeps a lag from winning by fitting noise; the regression (not a single energy
   envelope) lets each clip's voice and microphone pick the bands that move with its lips.
5. The two feature sets' score curves are averaged; the best lag is refined to a fraction of a frame by
   a parabola through the peak and its neighbours.

``raw_lag_frames`` > 0: the sound that goes with frame ``t`` comes after it. Even in perfectly muxed
video the lips lead the sound a little (the mouth opens before the voice is heard; and the image shows
an instant while the sound is integrated over the window), so the reported ``offset_frames`` is the raw
lag minus that natural lead, :data:`NATURAL_LEAD_S` (learned from clean clips, see the docs), converted
to frames: ``offset_frames`` > 0 means the audio is late (as ``ffmpeg -itsoffset +d`` makes it).

``confidence`` is how much the best lag stands out: its r minus the best r more than
``peak_halfwidth_frames`` away (0: another lag explains the lips as well; clean speech reaches 0.2-0.4).
A clip too short, without a face or without sound is not measured: the result holds ``None`` and why.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hdtf3d import threads
from hdtf3d.media.audio import slaney_mel_filterbank

#: the lips' natural lead over the sound in well-muxed video, seconds: the median raw lag of the 21 shared
#: clips (corpus and others) whose estimate has confidence >= 0.1 (docs/in-the-wild.md); subtracted
NATURAL_LEAD_S = 0.043
#: MediaPipe mesh ids: inner-lip centres (upper, lower), cheek contour points for the face width
INNER_LIP = (13, 14)
FACE_WIDTH = (234, 454)


@dataclass(frozen=True)
class AvOffsetConfig:
    """How the offset is searched for (module doc)."""

    max_lag_frames: int = 15  #: lags searched, ± frames (0.6 s at 25 fps)
    highpass_s: float = 0.6  #: moving-average window removed from both signals, seconds
    context_frames: int = 1  #: sound frames on each side of the lag that predict one opening
    ridge: float = 0.2  #: ridge penalty of the per-lag regression, per training frame (shrinkage)
    stft_sizes: tuple[int, ...] = (1024, 2048)  #: |STFT| window lengths (samples at 16 kHz)
    mel_bands: tuple[int, ...] = (16, 24)  #: mel bands of each window length (same order)
    min_frames: int = 50  #: fewer usable frames than this (after the lag margins): not measured
    peak_halfwidth_frames: int = 3  #: lags within this of the best belong to its peak (confidence)
    #: what a run does with the estimate (CLI ``--max-av-offset``, ``--av-offset-action``, ``--av-align``)
    max_offset_frames: float | None = None  #: |offset| beyond this (when confident) is flagged / skipped
    beyond_max: str = "flag"  #: "flag": kept and flagged in footer and manifest; "skip": not published
    align: bool = False  #: shift the stored wav by the confident estimate (recorded in the footer)
    min_confidence: float = 0.1  #: below this an estimate is neither acted on nor flagged
    min_audio_rms: float = 1e-4  #: quieter soundtracks (full scale 1.0) are silent: not measured


@dataclass(frozen=True)
class AvOffset:
    """One clip's estimate; every number is None when it was not measured (``reason`` says why)."""

    offset_frames: float | None  #: audio late (+) / early (-), frames, natural lead removed
    raw_lag_frames: float | None  #: the best lag itself (lips lead the sound by it), frames
    confidence: float | None  #: r at the best lag minus the best r away from its peak (module doc)
    peak_r: float | None  #: cross-validated r of the regression at the best lag
    fps: float
    reason: str | None = None  #: why there is no estimate, else None

    def to_json(self) -> dict[str, Any]:
        """Footer/manifest form, rounded to a stated precision (0.01 frame, 0.001 r and confidence) so
        that the stored bytes do not depend on last-bit rounding of the FFT or BLAS."""

        def rnd(x: float | None, digits: int) -> float | None:
            return None if x is None else round(float(x), digits)

        return {
            "offset_frames": rnd(self.offset_frames, 2),
            "offset_s": rnd(None if self.offset_frames is None else self.offset_frames / self.fps, 4),
            "raw_lag_frames": rnd(self.raw_lag_frames, 2),
            "confidence": rnd(self.confidence, 3),
            "peak_r": rnd(self.peak_r, 3),
            "natural_lead_s": NATURAL_LEAD_S,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class AvDecision:
    """What a run does with one clip's estimate (:func:`decide`)."""

    flagged: bool | None  #: beyond ``max_offset_frames``; None: not checked (no maximum, not confident)
    skip: bool  #: do not publish the clip (``beyond_max == "skip"`` and flagged)
    shift_s: float | None  #: shift applied to the stored wav (``align``), None when none was applied
    note: str | None  #: why nothing was checked or applied, else None

    def to_json(self) -> dict[str, Any]:
        return {"flagged": self.flagged,
                "aligned_shift_s": None if self.shift_s is None else round(self.shift_s, 4),
                "decision_note": self.note}


def decide(estimate: AvOffset, config: AvOffsetConfig) -> AvDecision:
    """Flag, skip or align on ``estimate`` as ``config`` says; only a confident estimate is acted on."""
    if config.beyond_max not in ("flag", "skip"):
        raise ValueError(f"beyond_max must be 'flag' or 'skip', not {config.beyond_max!r}")
    confident = (estimate.offset_frames is not None and estimate.confidence is not None
                 and estimate.confidence >= config.min_confidence)
    note = None if confident else (estimate.reason or f"confidence below {config.min_confidence}")
    flagged = None
    if config.max_offset_frames is not None and confident and estimate.offset_frames is not None:
        flagged = abs(estimate.offset_frames) > config.max_offset_frames
    shift = None
    if config.align and confident and estimate.offset_frames is not None:
        shift = -estimate.offset_frames / estimate.fps  # audio late by d: move it d earlier
    skip = bool(flagged) and config.beyond_max == "skip"
    return AvDecision(flagged, skip, shift, note if (config.align or config.max_offset_frames is not None)
                      else None)


def mouth_opening(landmarks_px: np.ndarray) -> np.ndarray:
    """Inner-lip opening over face width. landmarks_px: (N, 478, 2) -> (N,) float64 (NaN where no face)."""
    lm = np.asarray(landmarks_px, dtype=np.float64)
    width = np.linalg.norm(lm[:, FACE_WIDTH[0]] - lm[:, FACE_WIDTH[1]], axis=1)
    opening = np.linalg.norm(lm[:, INNER_LIP[0]] - lm[:, INNER_LIP[1]], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(width > 0, opening / width, np.nan)


def frame_log_mel(samples: np.ndarray, sample_rate: int, timestamps_s: np.ndarray, fps: float,
                  n_fft: int, n_mels: int) -> np.ndarray:
    """Log mel energy of a periodic-Hann window of ``n_fft`` samples centred on each frame's display
    interval (``t + 0.5 / fps``; zeros beyond the track). samples: (S,); timestamps_s: (N,) -> (N, n_mels)."""
    x = np.asarray(samples, np.float64).reshape(-1)
    half = n_fft // 2
    padded = np.concatenate([np.zeros(half), x, np.zeros(half)])
    centre = np.rint((np.asarray(timestamps_s, np.float64) + 0.5 / fps) * sample_rate).astype(np.int64)
    start = np.clip(centre, 0, x.size)  # index into padded: centre - half + half
    windows = np.lib.stride_tricks.sliding_window_view(padded, n_fft)[start]  # (N, n_fft)
    hann = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n_fft) / n_fft)
    power = np.abs(np.fft.rfft(windows * hann, axis=1)) ** 2
    fb = slaney_mel_filterbank(sample_rate, n_fft, n_mels, 80.0, 7600.0)
    return np.asarray(np.log(power @ fb.T + 1e-10))


def highpass(x: np.ndarray, window: int) -> np.ndarray:
    """``x`` minus its centred moving average over ``window`` (odd) frames, edges padded. (N, ...) -> same."""
    pad = window // 2
    padded = np.pad(x, [(pad, pad)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    csum = np.cumsum(padded, axis=0, dtype=np.float64)
    csum = np.concatenate([np.zeros((1, *x.shape[1:])), csum], axis=0)
    return np.asarray(x - (csum[window:] - csum[:-window]) / window)


def _standardise(x: np.ndarray) -> np.ndarray:
    return np.asarray((x - x.mean(axis=0)) / (x.std(axis=0) + 1e-9))


def lag_scores(opening: np.ndarray, valid: np.ndarray, sound: np.ndarray, config: AvOffsetConfig
               ) -> tuple[np.ndarray, np.ndarray]:
    """Cross-validated r of sound -> opening for every lag. opening: (N,), valid: (N,) bool, sound: (N, B).

    Returns (lags (L,) int, scores (L,) float64); NaN scores where a fold is degenerate."""
    n, k_max, c = len(opening), config.max_lag_frames, config.context_frames
    lags = np.arange(-k_max, k_max + 1)
    frames = np.arange(k_max + c, n - k_max - c)
    frames = frames[valid[frames]]  # the same frames for every lag
    half = len(frames) // 2
    folds = ((frames[half:], frames[:half]), (frames[:half], frames[half:]))
    scores = np.full(len(lags), np.nan)
    for i, lag in enumerate(lags):
        pred, true = [], []
        for train, test in folds:
            a_train = _design(sound, train + lag, c)
            gram = a_train.T @ a_train + config.ridge * len(train) * np.eye(a_train.shape[1])
            w = np.linalg.solve(gram, a_train.T @ opening[train])
            pred.append(_design(sound, test + lag, c) @ w)
            true.append(opening[test])
        p, t = np.concatenate(pred), np.concatenate(true)
        if p.std() > 0 and t.std() > 0:
            scores[i] = float(np.corrcoef(p, t)[0, 1])
    return lags, scores


def _design(sound: np.ndarray, at: np.ndarray, context: int) -> np.ndarray:
    """Rows [sound[at - c], …, sound[at + c], 1]. sound: (N, B), at: (R,) -> (R, (2c + 1) B + 1)."""
    cols = [sound[at + d] for d in range(-context, context + 1)]
    return np.concatenate([*cols, np.ones((len(at), 1))], axis=1)


def estimate_av_offset(landmarks_px: np.ndarray, face_found: np.ndarray, samples: np.ndarray,
                       sample_rate: int, timestamps_s: np.ndarray, fps: float,
                       config: AvOffsetConfig | None = None) -> AvOffset:
    """The clip's audio-video offset (module doc).

    landmarks_px: (N, 478, 2); face_found: (N,) bool; samples: (S,) float mono in [-1, 1] starting at the
    first frame's timestamp; timestamps_s: (N,) frame presentation times; fps: the clip's frame rate."""
    config = config or AvOffsetConfig()
    opening = mouth_opening(landmarks_px)
    valid = np.asarray(face_found, bool) & np.isfinite(opening)
    usable = int(valid[config.max_lag_frames + config.context_frames:
                       len(valid) - config.max_lag_frames - config.context_frames].sum())
    audio = np.asarray(samples, np.float64).reshape(-1)
    if usable < config.min_frames:
        return _unmeasured(fps, f"{usable} usable frames with a face (at least {config.min_frames} needed)")
    if audio.size == 0 or float(np.sqrt(np.mean(audio**2))) < config.min_audio_rms:
        return _unmeasured(fps, "no sound (silent or missing audio track)")
    if float(np.std(opening[valid])) == 0.0:
        return _unmeasured(fps, "the lips do not move")
    filled = np.interp(np.arange(len(opening)), np.flatnonzero(valid), opening[valid])
    window = max(3, int(round(config.highpass_s * fps)) | 1)
    lips = _standardise(highpass(filled, window))
    curves = []
    with threads.single_thread_blas():  # small products: threads only cost, and the bits stay put
        for n_fft, n_mels in zip(config.stft_sizes, config.mel_bands, strict=True):
            sound = frame_log_mel(audio, sample_rate, timestamps_s, fps, n_fft, n_mels)
            lags, scores = lag_scores(lips, valid, _standardise(highpass(sound, window)), config)
            curves.append(scores)
    curve = np.mean(curves, axis=0)
    if not np.isfinite(curve).all():
        return _unmeasured(fps, "degenerate signals (constant sound or lips in a fold)")
    best = int(np.argmax(curve))
    if best in (0, len(curve) - 1):
        return _unmeasured(fps, f"the best lag is at the edge of the ±{config.max_lag_frames}-frame search "
                           "(offset larger, or lips and sound unrelated)")
    raw = float(lags[best]) + _parabola_offset(curve, best)
    away = np.abs(lags - lags[best]) > config.peak_halfwidth_frames
    confidence = float(curve[best] - curve[away].max()) if away.any() else 0.0
    return AvOffset(raw - NATURAL_LEAD_S * fps, raw, confidence, float(curve[best]), fps)


def _parabola_offset(curve: np.ndarray, i: int) -> float:
    """Sub-frame position of the peak at ``i`` from a parabola through it and its neighbours (in ±0.5)."""
    if i == 0 or i == len(curve) - 1:
        return 0.0
    left, mid, right = curve[i - 1], curve[i], curve[i + 1]
    denom = left - 2.0 * mid + right
    return float(np.clip(0.5 * (left - right) / denom, -0.5, 0.5)) if denom < 0 else 0.0


def _unmeasured(fps: float, reason: str) -> AvOffset:
    return AvOffset(None, None, None, None, fps, reason)


def shift_audio(samples: np.ndarray, sample_rate: int, shift_s: float) -> np.ndarray:
    """``samples`` delayed by ``shift_s`` (> 0: audio later, zeros in front; < 0: earlier), same length.

    What ``--av-align`` applies with ``-offset_s`` to undo a measured offset, and what tests use to make
    offsets of a known size. samples: (S,) -> (S,)."""
    x = np.asarray(samples)
    n = int(round(abs(shift_s) * sample_rate))
    if n == 0:
        return x.copy()
    pad = np.zeros(min(n, x.size), dtype=x.dtype)
    return np.concatenate([pad, x[: x.size - n]]) if shift_s > 0 else np.concatenate([x[n:], pad])

"""Training pairs in sync: each clip's audio-video offset taken out of the audio windows it teaches with.

Web clips carry their audio a few frames early or late (issue 23; the corpus's clips measure from -3 to
+9 frames of raw lag). A network trained on such pairs may learn a blur of their shifts (on held-out
speakers the default model is late by one to two frames, and the lag differs from clip to clip). With
``align_audio``
(:class:`~hdtf3d.train.config.ModelConfig`, ``train --align-audio``; off by default: measured, it did not
help on the corpus, docs/training.md) every training and validation clip
cuts its mel windows at ``t + shift`` instead of ``t``, where ``shift`` is the clip's measured offset
(:mod:`hdtf3d.quality.av_offset`; audio late by d seconds: shift +d), so every pair carries only the
natural lead of the lips over the sound.

Where the offset comes from, in order:

1. the shard footer's ``stats.av_offset`` (``hdtf3d track`` writes it): used when its confidence reaches
   :attr:`~hdtf3d.quality.av_offset.AvOffsetConfig.min_confidence`; a clip whose wav was already shifted
   (``aligned_shift_s``, ``--av-align``) is in sync (shift 0);
2. a shard written before the footer had it: measured now from the stored landmarks and the wav (the
   same estimator, ~0.1 s per clip);
3. otherwise (not measured, not confident): no shift.

Evaluation never shifts: a test clip is scored against its audio as it is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hdtf3d.media.audio import Audio
from hdtf3d.quality.av_offset import AvOffsetConfig, estimate_av_offset
from hdtf3d.shards.reader import Shard


@dataclass(frozen=True)
class AudioShift:
    """How far a clip's audio windows are moved (:func:`audio_shift`)."""

    shift_s: float  #: seconds added to the frame times where the mel windows are cut (0: none)
    source: str  #: "footer", "measured", "already aligned" or "none"
    offset_frames: float | None  #: the estimate the shift came from (None: not measured / not confident)


def _from_estimate(offset_frames: Any, confidence: Any, fps: float, source: str,
                   config: AvOffsetConfig) -> AudioShift:
    if offset_frames is None or confidence is None or float(confidence) < config.min_confidence:
        return AudioShift(0.0, "none", None)
    return AudioShift(float(offset_frames) / fps, source, float(offset_frames))


def audio_shift(shard: Shard, audio: Audio, config: AvOffsetConfig | None = None) -> AudioShift:
    """The shift of one clip's audio windows (module doc). ``shard``: the clip's shard; ``audio``: its wav."""
    config = config or AvOffsetConfig()
    fps = float(shard.metadata.get("fps") or 0.0)
    if not np.isfinite(fps) or fps <= 0:
        return AudioShift(0.0, "none", None)
    stored = (shard.metadata.get("stats") or {}).get("av_offset")
    if isinstance(stored, dict):
        if stored.get("aligned_shift_s") is not None:
            return AudioShift(0.0, "already aligned", None)
        return _from_estimate(stored.get("offset_frames"), stored.get("confidence"), fps, "footer", config)
    estimate = estimate_av_offset(shard.array("landmarks_px"), shard.array("face_found"), audio.samples,
                                  audio.sample_rate, shard.array("timestamp_s"), fps, config)
    return _from_estimate(estimate.offset_frames, estimate.confidence, fps, "measured", config)

"""A synthetic talking clip with a known audio-video lag (for the offset estimator and the trainer's sync)."""

from __future__ import annotations

import numpy as np

from hdtf3d.quality.av_offset import INNER_LIP

SR = 16000  #: sample rate of the synthetic audio, Hz


def synthetic_talking_clip(lag_frames: int, n: int = 250, fps: float = 25.0, seed: int = 0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A 'speaker' whose voice is noise modulated by a syllable envelope and whose inner lips open with
    that envelope, ``lag_frames`` frames BEFORE the sound (the audio late by that lag).

    Returns (landmarks (n, 478, 2), face_found (n,), samples (S,), timestamps (n,))."""
    rng = np.random.default_rng(seed)
    # syllables: random bursts of 3-8 frames, pauses of 2-10 frames
    env = np.zeros(n + 40)
    t = 0
    while t < len(env):
        length = int(rng.integers(3, 9))
        burst = np.hanning(length + 2)[1:-1] * rng.uniform(0.5, 1.0)
        env[t:t + length] = burst[: len(env[t:t + length])]
        t += length + int(rng.integers(2, 11))
    lips = env[20:20 + n]  # opening at frame i follows the envelope at i
    sound_env = np.repeat(env[20 - lag_frames:20 - lag_frames + n], SR // int(fps))  # sound lags the lips
    noise = rng.standard_normal(sound_env.size + 64)
    band = np.convolve(noise, np.hanning(64) / 32, "valid")[: sound_env.size]
    samples = 0.3 * sound_env * band + 1e-3 * rng.standard_normal(sound_env.size)
    lm = np.tile(rng.uniform(100, 400, (1, 478, 2)), (n, 1, 1))
    lm[:, 234], lm[:, 454] = (150.0, 250.0), (350.0, 250.0)  # face width 200 px
    lm[:, INNER_LIP[0]] = (250.0, 300.0)
    lm[:, INNER_LIP[1], 0] = 250.0
    lm[:, INNER_LIP[1], 1] = 300.0 + 30.0 * lips + rng.normal(0, 0.3, n)
    return lm, np.ones(n, bool), samples, np.arange(n) / fps

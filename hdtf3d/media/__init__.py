"""Media I/O: streaming video decode (:mod:`.decode`) and audio + mel features (:mod:`.audio`)."""

from hdtf3d.media.audio import Audio, MelConfig, load_audio, log_mel, mel_windows, wav_bytes
from hdtf3d.media.decode import (
    DecodeConfig,
    DecodeStats,
    TruncatedMediaError,
    VideoInfo,
    iter_frame_batches,
    probe_video,
)

__all__ = [
    "Audio",
    "DecodeConfig",
    "DecodeStats",
    "MelConfig",
    "TruncatedMediaError",
    "VideoInfo",
    "iter_frame_batches",
    "load_audio",
    "log_mel",
    "mel_windows",
    "probe_video",
    "wav_bytes",
]

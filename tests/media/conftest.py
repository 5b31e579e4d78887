"""Builders for tiny synthetic media written with PyAV (64×48 video, ~1 s audio)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace

import av
import av.audio.stream
import av.container
import av.video.stream
import numpy as np
import pytest

W, H = 64, 48
VIDEO_CODEC = "libx264" if "libx264" in av.codecs_available else "mpeg4"


def level_frame(i: int) -> np.ndarray:
    """(H, W, 3) uint8 flat frame whose grey level encodes its index (6·i)."""
    return np.full((H, W, 3), (6 * i) % 256, dtype=np.uint8)


def pattern_frame() -> np.ndarray:
    """(H, W, 3) uint8 asymmetric pattern: white block top-left, grey block top-right, 16-px aligned."""
    img = np.zeros((H, W, 3), dtype=np.uint8)
    img[0:16, 0:16] = 255
    img[0:16, 48:64] = 128
    return img


def sine(rate: int, seconds: float, freq: float = 1000.0, amp: float = 0.5) -> np.ndarray:
    """(S,) float64 sine tone."""
    t = np.arange(int(round(rate * seconds))) / rate
    return amp * np.sin(2 * np.pi * freq * t)


def _to_format(x: np.ndarray, fmt: str) -> np.ndarray:
    base = fmt.rstrip("p")
    if base == "s16":
        return np.round(x * 32767).astype(np.int16)
    if base == "s32":  # 24-bit samples in a 32-bit container: low byte zero
        return (np.round(x * (2**23 - 1)).astype(np.int32) << 8).astype(np.int32)
    return x.astype(np.float32)


def _audio_stream(container: av.container.OutputContainer, channels: int, rate: int, codec: str,
                  fmt: str) -> av.audio.stream.AudioStream:
    stream = container.add_stream(codec, rate=rate, layout="stereo" if channels == 2 else "mono")
    assert isinstance(stream, av.audio.stream.AudioStream)
    stream.format = fmt
    return stream


def _encode_audio(container: av.container.OutputContainer, stream: av.audio.stream.AudioStream,
                  channels: np.ndarray) -> None:
    """Encode channels (C, S) float in [-1, 1] into the audio stream."""
    layout = "stereo" if channels.shape[0] == 2 else "mono"
    fmt, rate = stream.format.name, stream.rate
    step = 1024
    for i in range(0, channels.shape[1], step):
        part = _to_format(channels[:, i : i + step], fmt)
        arr = part if fmt.endswith("p") else part.T.reshape(1, -1)
        frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(arr), format=fmt, layout=layout)
        frame.sample_rate = rate
        frame.pts = i
        frame.time_base = Fraction(1, rate)
        for packet in stream.encode(frame):
            container.mux(packet)
    for packet in stream.encode():
        container.mux(packet)


def write_audio(path: Path, channels: np.ndarray, rate: int, codec: str, fmt: str) -> Path:
    """Audio-only file. channels: (C, S) float in [-1, 1]."""
    with av.open(str(path), "w") as container:
        _encode_audio(container, _audio_stream(container, channels.shape[0], rate, codec, fmt), channels)
    return path


def write_video(
    path: Path,
    frames: Sequence[np.ndarray],
    pts_ms: Sequence[int] | None = None,
    fps: int = 25,
    rotation: int | None = None,
    hflip: bool = False,
    audio: tuple[np.ndarray, int] | None = None,
    faststart: bool = False,
    gop: int | None = None,
) -> Path:
    """Write (H, W, 3) uint8 frames; explicit pts in ms (time base 1/1000) for VFR; optional display
    rotation (counter-clockwise degrees) / mirror, an AAC track (channels (C, S), rate), a keyframe
    interval (gop frames)."""
    options = {"movflags": "faststart"} if faststart else {}
    with av.open(str(path), "w", options=options) as container:
        stream = container.add_stream(VIDEO_CODEC, rate=fps)
        assert isinstance(stream, av.video.stream.VideoStream)
        stream.width, stream.height = frames[0].shape[1], frames[0].shape[0]
        stream.pix_fmt = "yuv420p"
        if gop is not None:  # keyframe interval (frames)
            stream.codec_context.gop_size = gop
        if pts_ms is not None:
            stream.codec_context.time_base = Fraction(1, 1000)
            stream.time_base = Fraction(1, 1000)
        if rotation is not None or hflip:
            stream.set_display_rotation(rotation or 0, hflip=hflip)
        astream = _audio_stream(container, audio[0].shape[0], audio[1], "aac", "fltp") if audio else None
        for i, img in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            if pts_ms is not None:
                frame.pts = int(pts_ms[i])
                frame.time_base = Fraction(1, 1000)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
        if audio is not None and astream is not None:
            _encode_audio(container, astream, audio[0])
    return path


CFR_FRAMES = 40  # 1.6 s at 25 fps
VFR_PTS_MS = [0, 40, 70, 150, 160, 300, 333, 500, 520, 700, 1000, 1010, 1300]


@pytest.fixture(scope="session")
def media_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("media")


@pytest.fixture(scope="session")
def cfr_clip(media_dir: Path) -> Path:
    """25 fps, 40 frames with index-coded grey levels, AAC 44.1 kHz stereo 1 kHz sine (amp 0.5)."""
    tone = sine(44100, CFR_FRAMES / 25)
    return write_video(media_dir / "cfr.mp4", [level_frame(i) for i in range(CFR_FRAMES)],
                       audio=(np.stack([tone, tone]), 44100))


@pytest.fixture(scope="session")
def vfr_clip(media_dir: Path) -> Path:
    """Irregular pts (ms), time base 1/1000, no audio."""
    frames = [level_frame(i) for i in range(len(VFR_PTS_MS))]
    return write_video(media_dir / "vfr.mp4", frames, pts_ms=VFR_PTS_MS)


@pytest.fixture(scope="session")
def make_video(media_dir: Path) -> Callable[..., Path]:
    """Factory: make_video(name, frames, **write_video options) -> path in the session media dir."""

    def make(name: str, frames: Sequence[np.ndarray], **kwargs: object) -> Path:
        return write_video(media_dir / name, frames, **kwargs)  # type: ignore[arg-type]

    return make


@pytest.fixture(scope="session")
def make_audio(media_dir: Path) -> Callable[..., Path]:
    """Factory: make_audio(name, channels (C, S), rate, codec, fmt) -> path."""

    def make(name: str, channels: np.ndarray, rate: int, codec: str, fmt: str) -> Path:
        return write_audio(media_dir / name, channels, rate, codec, fmt)

    return make


@pytest.fixture(scope="session")
def synth() -> SimpleNamespace:
    """The builders and constants above, for tests (conftest modules are not importable by name)."""
    return SimpleNamespace(level_frame=level_frame, pattern_frame=pattern_frame, sine=sine,
                           cfr_frames=CFR_FRAMES, vfr_pts_ms=VFR_PTS_MS, width=W, height=H)

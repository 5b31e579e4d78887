"""Bad and unusual inputs, generated in code (PyAV/numpy/PIL): tiny clips, faces from the committed demo clip.

Every builder writes one file into a folder and returns its path; nothing large is committed.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path

import av
import av.audio.stream
import av.video.stream
import cv2
import numpy as np

DEMO = Path(__file__).resolve().parents[2] / "demo" / "hdtf_RD_Radio34_000.mp4"
SIZE = 128  #: side of the generated face clips (px)


@functools.lru_cache(maxsize=1)
def _demo_frames() -> tuple[np.ndarray, ...]:
    """The demo clip's first 30 frames, (SIZE, SIZE, 3) uint8 RGB each."""
    out = []
    with av.open(str(DEMO)) as c:
        for frame in c.decode(video=0):
            rgb = frame.to_ndarray(format="rgb24")
            out.append(cv2.resize(rgb, (SIZE, SIZE), interpolation=cv2.INTER_AREA))
            if len(out) == 30:
                break
    return tuple(out)


def faces(n: int) -> list[np.ndarray]:
    """``n`` consecutive face frames (repeating the first 30 of the demo clip)."""
    frames = _demo_frames()
    return [frames[i % len(frames)] for i in range(n)]


def tone(seconds: float, rate: int, channels: int = 1) -> np.ndarray:
    """(C, S) float32 speech-band tone mix at -12 dBFS."""
    t = np.arange(int(round(seconds * rate))) / rate
    x = 0.25 * np.sin(2 * np.pi * 220 * t) * (1 + 0.5 * np.sin(2 * np.pi * 3 * t))
    return np.repeat(x[None].astype(np.float32), channels, axis=0)


def write_clip(
    path: Path,
    frames: Sequence[np.ndarray],
    fps: int = 25,
    audio: tuple[np.ndarray, int] | None = None,
    codec: str = "libx264",
    pts: Sequence[int] | None = None,
    rotation: int | None = None,
    faststart: bool = False,
) -> Path:
    """Encode RGB frames (+ AAC audio (C, S) float at its rate); ``pts`` in 1/1000 s for VFR/odd timing;
    ``faststart``: the mp4 index first (a truncated copy still opens)."""
    with av.open(str(path), "w", options={"movflags": "faststart"} if faststart else {}) as c:
        v = c.add_stream(codec, rate=fps)
        assert isinstance(v, av.video.stream.VideoStream)
        v.width, v.height, v.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        if pts is not None:
            v.codec_context.time_base = v.time_base = Fraction(1, 1000)
        if rotation is not None:
            v.set_display_rotation(rotation)
        a = None
        if audio is not None:
            a = c.add_stream("aac", rate=audio[1], layout="mono" if audio[0].shape[0] == 1 else "stereo")
            assert isinstance(a, av.audio.stream.AudioStream)
        for i, img in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            if pts is not None:
                frame.pts, frame.time_base = int(pts[i]), Fraction(1, 1000)
            c.mux(v.encode(frame))
        c.mux(v.encode())
        if a is not None and audio is not None:
            _encode_aac(c, a, *audio)
    return path


def _encode_aac(c: av.container.OutputContainer, a: av.audio.stream.AudioStream, x: np.ndarray,
                rate: int) -> None:
    layout = "mono" if x.shape[0] == 1 else "stereo"
    for start in range(0, x.shape[1], 1024):
        frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(x[:, start : start + 1024]), format="fltp",
                                           layout=layout)
        frame.sample_rate, frame.pts, frame.time_base = rate, start, Fraction(1, rate)
        c.mux(a.encode(frame))
    c.mux(a.encode())


def write_still(path: Path, image: np.ndarray, icc: bool = True) -> Path:
    """A PNG (with an sRGB ICC profile, like most camera/phone exports) at ``path``, whatever its suffix."""
    from PIL import Image, ImageCms

    extra = {"icc_profile": ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()} if icc else {}
    Image.fromarray(image).save(path, format="PNG", **extra)
    return path


def corrupt_packet(src: Path, dst: Path, index: int) -> Path:
    """Copy of ``src`` whose video packet ``index`` has its payload after 8 bytes overwritten (0xff)."""
    with av.open(str(src)) as c:
        where = [(p.pos, p.size) for p in c.demux(video=0) if p.size]
    data = bytearray(src.read_bytes())
    pos, size = where[index]
    data[pos + 8 : pos + size] = b"\xff" * (size - 8)
    dst.write_bytes(bytes(data))
    return dst


def truncate(src: Path, dst: Path, keep: float) -> Path:
    """The first ``keep`` fraction of ``src``'s bytes."""
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * keep)])
    return dst

"""Writing small test videos (shared by the tests that make their own clips)."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np


def encode_rgb_frames(dst: Path, frames: list[np.ndarray], fps: int = 25) -> Path:
    """``frames`` ((H, W, 3) uint8 RGB each) as an H.264 video at ``fps`` (MPEG-4 Part 2 where PyAV has no
    libx264), yuv420p; returns ``dst``."""
    with av.open(str(dst), "w") as out:
        stream = out.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return dst


def decoded_frames(src: Path, start: int, count: int) -> list[np.ndarray]:
    """Frames ``start … start + count - 1`` of the video ``src`` as (H, W, 3) uint8 RGB arrays."""
    with av.open(str(src)) as container:
        frames = []
        for frame in container.decode(video=0):
            if len(frames) == start + count:
                break
            frames.append(frame.to_ndarray(format="rgb24"))
    return frames[start:]


def cut_packets(src: Path, dst: Path, seconds: float, faststart: bool = False) -> bytes:
    """The first ``seconds`` of ``src`` (video + audio packets copied, no re-encode) as an mp4."""
    options = {"movflags": "faststart"} if faststart else {}
    with av.open(str(src)) as inp, av.open(str(dst), "w", format="mp4", options=options) as out:
        vin, ain = inp.streams.video[0], inp.streams.audio[0]
        vout, aout = out.add_stream_from_template(vin), out.add_stream_from_template(ain)
        for pkt in inp.demux(vin, ain):
            if pkt.dts is None or pkt.pts is None or float(pkt.pts * pkt.time_base) >= seconds:
                continue
            pkt.stream = vout if pkt.stream.type == "video" else aout
            out.mux(pkt)
    return dst.read_bytes()


def encode_av(dst: Path, frames: list[np.ndarray], audio: np.ndarray, sample_rate: int = 16000,
              fps: int = 25) -> Path:
    """``frames`` ((H, W, 3) uint8 RGB each) as H.264 (MPEG-4 Part 2 where PyAV has no libx264) and the
    mono float ``audio`` ((S,) in [-1, 1]) as 16-bit PCM, both starting at 0, in Matroska (PCM: no
    encoder delay, so sound and pictures stay as given); returns ``dst``."""
    pcm = (np.clip(np.asarray(audio, np.float64), -1.0, 1.0) * 32767.0).round().astype("<i2")
    with av.open(str(dst), "w", format="matroska") as out:
        stream = out.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        sound = out.add_stream("pcm_s16le", rate=sample_rate, layout="mono")
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
        for start in range(0, len(pcm), 1024):
            chunk = av.AudioFrame.from_ndarray(pcm[None, start : start + 1024], format="s16", layout="mono")
            chunk.sample_rate, chunk.pts = sample_rate, start
            for packet in sound.encode(chunk):
                out.mux(packet)
        for packet in sound.encode():
            out.mux(packet)
    return dst

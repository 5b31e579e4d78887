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

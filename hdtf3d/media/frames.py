"""Decoded video frames -> RGB batches: colour conversion, display orientation, preallocated buffers."""

from __future__ import annotations

from fractions import Fraction

import av
import numpy as np

from hdtf3d.media.orientation import Orientation, orient_into
from hdtf3d.types import FrameBatch

_FULL_RANGE = 2  # AVCOL_RANGE_JPEG


def _rgb_into(frame: av.VideoFrame, orientation: Orientation, out: np.ndarray) -> None:
    """Convert a decoded frame to RGB24 (libswscale), orient it and write it into out (H', W', 3) uint8.

    The frame's own colour matrix (BT.601/709...) and range (limited/full; unspecified = limited) are used;
    passing the range explicitly for limited-range frames would leave swscale's fast path (3x slower).
    """
    if frame.format.name == "rgb24":
        rgb = frame
    elif int(frame.color_range) == _FULL_RANGE and not frame.format.name.startswith("yuvj"):
        rgb = frame.reformat(format="rgb24", src_color_range="JPEG", dst_color_range="JPEG")
    else:  # limited range (or yuvj*, full range by definition): libswscale's fast default path
        rgb = frame.reformat(format="rgb24")
    plane = rgb.planes[0]
    h, w = rgb.height, rgb.width
    rows = np.frombuffer(memoryview(plane), dtype=np.uint8).reshape(h, plane.line_size)
    orient_into(rows[:, : w * 3].reshape(h, w, 3), orientation, out)


class BatchBuilder:
    """Fills preallocated (B, H, W, 3) buffers with decoded frames and emits FrameBatch objects."""

    def __init__(self, batch_size: int, tb: Fraction, origin_ticks: int, width: int, height: int,
                 orientation: Orientation) -> None:
        self.batch_size = batch_size
        self.tb = tb
        self.origin = origin_ticks
        self.orientation = orientation
        shown = (width, height) if orientation.transpose else (height, width)
        self.shape = (batch_size, *shown, 3)
        self.buffer: np.ndarray | None = None
        self.pts: list[int] = []
        self.count = 0

    def add(self, frame: av.VideoFrame, pts: int) -> None:
        if self.buffer is None:
            self.buffer = np.empty(self.shape, dtype=np.uint8)
        _rgb_into(frame, self.orientation, self.buffer[len(self.pts)])
        self.pts.append(pts)

    @property
    def full(self) -> bool:
        return len(self.pts) >= self.batch_size

    def flush(self) -> FrameBatch | None:
        n = len(self.pts)
        if n == 0 or self.buffer is None:
            return None
        images = self.buffer[:n]
        rel = np.asarray(self.pts, dtype=np.int64) - self.origin
        timestamps = rel.astype(np.float64) * (self.tb.numerator / self.tb.denominator)
        indices = np.arange(self.count, self.count + n, dtype=np.int64)
        self.count += n
        self.pts = []
        self.buffer = None  # the emitted batch owns the old buffer
        return FrameBatch(images=images, timestamps_s=timestamps, frame_indices=indices)

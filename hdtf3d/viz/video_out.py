"""H.264 overlay video output (PyAV), written to a temp file and renamed into place on success."""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import av
import numpy as np


class OverlayVideoWriter:
    """Encode RGB frames (H, W, 3) uint8 at a constant ``fps`` (+ optional mono audio) into ``path``.

    Frames are cropped to even width/height (yuv420p). Nothing appears at ``path`` until ``close()``;
    ``abort()`` removes the temp file.
    """

    def __init__(self, path: Path, width: int, height: int, fps: float,
                 audio: np.ndarray | None = None, audio_rate: int = 16000) -> None:  # fmt: skip
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.tmp-{os.getpid()}{self.path.suffix}")
        self._container = av.open(str(self._tmp), "w")
        self._stream = self._container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        self._stream.width, self._stream.height = width // 2 * 2, height // 2 * 2
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": "20", "preset": "veryfast"}
        self._audio = audio
        self._astream = None
        if audio is not None:
            self._astream = self._container.add_stream("aac", rate=audio_rate)
            self._astream.layout = "mono"  # type: ignore[attr-defined]
        self._audio_rate = audio_rate
        self.frames = 0

    def add(self, image: np.ndarray) -> None:
        """Append one RGB frame (H, W, 3) uint8."""
        h, w = self._stream.height, self._stream.width
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image[:h, :w]), format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush video, encode the audio track, and move the file into place."""
        for packet in self._stream.encode():
            self._container.mux(packet)
        if self._astream is not None and self._audio is not None:
            pcm = (np.clip(self._audio, -1.0, 1.0) * 32767.0).astype(np.int16)
            for s in range(0, pcm.shape[0], 1024):
                frame = av.AudioFrame.from_ndarray(pcm[None, s : s + 1024], format="s16", layout="mono")
                frame.sample_rate = self._audio_rate
                for packet in self._astream.encode(frame):
                    self._container.mux(packet)
            for packet in self._astream.encode():
                self._container.mux(packet)
        self._container.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop the partial output."""
        try:
            self._container.close()
        finally:
            self._tmp.unlink(missing_ok=True)

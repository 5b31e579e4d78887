"""Synthetic benchmark inputs made with PyAV: a clip looped to any length, cut or rescaled clips."""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from hdtf3d.media.decode import probe_video


def loop_clip(src: Path, dst: Path, seconds: float) -> Path:
    """Write ``dst``: ``src`` repeated (packets remuxed, no re-encode, audio kept) to >= ``seconds``.

    Every stream's timestamps are shifted by its own span per repetition, so they stay increasing.
    Cut the result to exactly ``seconds`` with ``ClipSpec(end_s=seconds)``.
    """
    loops = max(1, math.ceil(seconds / probe_video(src).duration_s))
    with av.open(str(src)) as first:
        spans: dict[int, int] = {}
        starts: dict[int, int] = {}
        for packet in first.demux():
            if packet.pts is None:
                continue
            i = packet.stream.index
            starts[i] = min(starts.get(i, packet.pts), packet.pts)
            spans[i] = max(spans.get(i, 0), packet.pts + (packet.duration or 0))
    spans = {i: end - starts[i] for i, end in spans.items()}
    with av.open(str(dst), "w") as out:
        with av.open(str(src)) as probe:
            outs = {s.index: out.add_stream_from_template(s) for s in probe.streams if s.index in spans}
        for k in range(loops):
            with av.open(str(src)) as inp:
                for packet in inp.demux():
                    i = packet.stream.index
                    if packet.pts is None or i not in outs:
                        continue
                    shift = k * spans[i]
                    packet.pts += shift
                    if packet.dts is not None:
                        packet.dts += shift
                    packet.stream = outs[i]
                    out.mux(packet)
    return dst


def encode_clip(
    src: Path, dst: Path, start_frame: int, num_frames: int, size: tuple[int, int] | None = None,
    letterbox: bool = False,
) -> Path:
    """Re-encode frames ``[start_frame, start_frame + num_frames)`` of ``src`` (video only) into ``dst``.

    size: (width, height) to rescale to (None keeps the source size); letterbox: keep the aspect
    ratio (scale to fit, centred on black) instead of stretching. H.264 when PyAV has libx264,
    MPEG-4 part 2 otherwise; constant frame rate equal to the source's.
    """
    info = probe_video(src)
    codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
    width, height = size or (info.width, info.height)
    rate = Fraction(info.fps).limit_denominator(1001)
    written = 0
    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        stream = out.add_stream(codec, rate=rate)
        assert isinstance(stream, av.VideoStream)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        if codec == "libx264":
            stream.options = {"preset": "ultrafast", "crf": "18"}
        for index, frame in enumerate(inp.decode(video=0)):
            if index < start_frame:
                continue
            if written >= num_frames:
                break
            if letterbox:
                boxed = _letterbox(frame.to_ndarray(format="rgb24"), width, height)
                image = av.VideoFrame.from_ndarray(boxed)
                image = image.reformat(format="yuv420p")
            else:
                image = frame.reformat(width=width, height=height, format="yuv420p")
            image.pts = written
            image.time_base = Fraction(1) / rate
            for packet in stream.encode(image):
                out.mux(packet)
            written += 1
        for packet in stream.encode(None):
            out.mux(packet)
    if written < num_frames:
        raise ValueError(
            f"{src}: only {written} of the {num_frames} frames asked for after frame {start_frame}"
        )
    return dst


def _letterbox(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """``rgb (h, w, 3)`` scaled to fit ``width x height`` with its aspect ratio, centred on black."""
    import cv2

    scale = min(width / rgb.shape[1], height / rgb.shape[0])
    w, h = round(rgb.shape[1] * scale), round(rgb.shape[0] * scale)
    out = np.zeros((height, width, 3), np.uint8)
    x, y = (width - w) // 2, (height - h) // 2
    out[y : y + h, x : x + w] = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_LINEAR)
    return out

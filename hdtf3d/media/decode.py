"""Streaming video decode with PyAV: RGB frames, exact timestamps, rotation applied.

Timeline conventions
--------------------
* ``start_s`` / ``end_s`` are seconds on the file's presentation timeline (``pts × time_base`` of the
  video stream), rounded to the nearest stream tick; the interval is half-open ``[start_s, end_s)``.
* ``FrameBatch.timestamps_s`` are ``(pts - origin) × time_base`` where the origin is ``start_s`` when
  given, else the video stream's start time (its first presentation timestamp). They come from each
  frame's own pts, so variable-frame-rate video keeps its real timing (never ``i / fps``).
  :func:`hdtf3d.media.audio.load_audio` uses the same origin, so sample ``k`` of the clip's audio sits
  at ``k / sample_rate`` on this timeline.
* Rotation/flip metadata (the display matrix, e.g. portrait phone video) is applied to the pixels the
  way ``ffmpeg`` auto-rotates; ``VideoInfo.width/height`` are the displayed (rotated) sizes.

Failures
--------
Unreadable input (missing, empty, not a media file, no video stream, broken header) raises
:class:`~hdtf3d.errors.MediaError`. Decoding goes packet by packet: a packet the decoder rejects (a
corrupt packet mid-file) is skipped and counted in :class:`DecodeStats`, and decoding carries on, as
``ffmpeg`` does. A failure *after* frames were decoded that ends the stream (the demuxer cannot read
further, or the stream ends well before the duration its header announces, i.e. a truncated file) first
yields the frames decoded so far and then raises :class:`TruncatedMediaError`, which carries
``frames_decoded`` so the caller can decide to keep the partial clip.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import av.container
import av.video.stream

from hdtf3d.errors import MediaError
from hdtf3d.media.frames import BatchBuilder
from hdtf3d.media.orientation import frame_orientation
from hdtf3d.media.packets import DecodeStats, ReadError, decode_skipping_bad_packets, one_line_reason
from hdtf3d.threads import current as current_threads
from hdtf3d.types import FrameBatch


class TruncatedMediaError(MediaError):
    """The stream stopped decoding part-way (decode error, or it ends before its header says).

    From :func:`iter_frame_batches`: the frames before the failure were already yielded and
    ``frames_decoded`` counts them. From :func:`hdtf3d.media.audio.load_audio`: ``frames_decoded`` is
    the number of output samples; call it with ``allow_truncated=True`` to get them.
    """

    def __init__(self, path: str | Path | None, reason: str, frames_decoded: int) -> None:
        super().__init__(path, reason)
        self.frames_decoded = frames_decoded


@dataclass(frozen=True)
class DecodeConfig:
    """Decoder options."""

    thread_type: str = "AUTO"  #: FFmpeg decoder threading: "AUTO", "FRAME", "SLICE" or "NONE"
    thread_count: int | None = None  #: decoder threads; None = hdtf3d.threads.current().intra_op, 0 = FFmpeg
    truncation_tolerance_frames: float = 2.0  #: frames the stream may end early before it counts as truncated


@dataclass(frozen=True)
class VideoInfo:
    """What :func:`probe_video` learns from the header and the first frame.

    ``width``/``height`` are the displayed sizes (after rotation). ``num_frames`` is the container's
    count or ``duration × fps`` (an estimate for VFR or index-less files). ``start_time_s`` is the
    absolute time of the first frame, the timestamp origin when no ``start_s`` is requested.
    """

    path: Path
    width: int
    height: int
    fps: float
    duration_s: float
    num_frames: int
    rotation_deg: int
    has_audio: bool
    codec: str
    start_time_s: float


def open_media(path: str | Path) -> av.container.InputContainer:
    """Open a media file for reading or raise MediaError with the reason (missing, empty, not media)."""
    p = Path(path)
    if not p.exists():
        raise MediaError(p, "file does not exist")
    if not p.is_file():
        raise MediaError(p, "not a regular file")
    if p.stat().st_size == 0:
        raise MediaError(p, "file is empty (0 bytes)")
    try:
        return av.open(str(p), mode="r")
    except (av.FFmpegError, OSError, UnicodeDecodeError) as exc:
        raise MediaError(p, f"cannot open as media: {one_line_reason(exc)}") from exc


def _video_stream(container: av.container.InputContainer, path: Path) -> av.video.stream.VideoStream:
    if not container.streams.video:
        raise MediaError(path, "no video stream")
    return container.streams.video[0]


def _configure_threads(stream: av.video.stream.VideoStream, config: DecodeConfig) -> None:
    stream.thread_type = config.thread_type
    count = current_threads().intra_op if config.thread_count is None else config.thread_count
    stream.codec_context.thread_count = count


def _stream_start_ticks(stream: av.video.stream.VideoStream) -> int | None:
    return int(stream.start_time) if stream.start_time is not None else None


def _nominal_fps(stream: av.video.stream.VideoStream) -> float:
    rate = stream.average_rate or stream.guessed_rate or stream.base_rate
    return float(rate) if rate else 0.0


def probe_video(path: str | Path) -> VideoInfo:
    """Header facts plus the display orientation (read from the first decoded frame)."""
    p = Path(path)
    container = open_media(p)
    try:
        stream = _video_stream(container, p)
        tb = stream.time_base
        if tb is None:
            raise MediaError(p, "video stream has no time base")
        try:
            first = next(decode_skipping_bad_packets(container, stream, DecodeStats()), None)
        except ReadError as exc:
            raise MediaError(p, f"cannot read the first video frame: {exc}") from exc
        if first is None:
            raise MediaError(p, "video stream has no decodable frame")
        orientation = frame_orientation(first, p, stream.codec_context.name)
        width, height = (first.height, first.width) if orientation.transpose else (first.width, first.height)
        fps = _nominal_fps(stream)
        if stream.duration is not None:
            duration = float(stream.duration * tb)
        elif container.duration is not None:
            duration = container.duration / av.time_base
        else:
            duration = 0.0
        num_frames = int(stream.frames) if stream.frames else int(round(duration * fps))
        start_ticks = _stream_start_ticks(stream)
        if start_ticks is None:
            start_ticks = first.pts if first.pts is not None else 0
        return VideoInfo(
            path=p,
            width=int(width),
            height=int(height),
            fps=fps,
            duration_s=duration,
            num_frames=num_frames,
            rotation_deg=orientation.rotation_deg,
            has_audio=bool(container.streams.audio),
            codec=stream.codec_context.name,
            start_time_s=float(start_ticks * tb),
        )
    finally:
        container.close()


def _to_ticks(seconds: float, tb: Fraction) -> int:
    return int(round(Fraction(seconds) / tb))


def _check_interval(path: Path, batch_size: int, start_s: float | None, end_s: float | None) -> None:
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    for name, value in (("start_s", start_s), ("end_s", end_s)):
        if value is not None and not math.isfinite(value):
            raise MediaError(path, f"{name} must be finite, got {value}")
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise MediaError(path, f"empty interval: end_s={end_s} <= start_s={start_s}")


def iter_frame_batches(
    path: str | Path,
    batch_size: int = 32,
    start_s: float | None = None,
    end_s: float | None = None,
    config: DecodeConfig | None = None,
    stats: DecodeStats | None = None,
) -> Iterator[FrameBatch]:
    """Stream the frames of ``[start_s, end_s)`` as batches.

    Yields FrameBatch(images (B, H, W, 3) uint8 RGB rotated for display, timestamps_s (B,) float64 from
    the clip origin, frame_indices (B,) int64 from 0); the last batch may be shorter. Only one batch of
    frames is held in memory. Seeks to the keyframe before ``start_s`` and decodes-and-discards up to it.

    A packet the decoder rejects is skipped and decoding goes on (as ``ffmpeg`` does); ``stats``, when
    given, counts the skipped packets. Raises MediaError before the first batch for unreadable input or
    an empty interval, and TruncatedMediaError after the frames decoded so far when the file cannot be
    read further or ends before its header says (see module doc).
    """
    p = Path(path)
    cfg = config or DecodeConfig()
    _check_interval(p, batch_size, start_s, end_s)
    counts = stats if stats is not None else DecodeStats()
    try:
        yield from _decode_clip(p, batch_size, start_s, end_s, cfg, True, counts)
    except _SeekOvershoot:  # raised on the first decoded frame, before anything was yielded
        counts.skipped_packets, counts.first_error = 0, None
        yield from _decode_clip(p, batch_size, start_s, end_s, cfg, False, counts)


class _SeekOvershoot(Exception):
    """The seek landed after the requested start (the demuxer's index was wrong)."""


def _decode_clip(path: Path, batch_size: int, start_s: float | None, end_s: float | None, cfg: DecodeConfig,
                 seek: bool, stats: DecodeStats) -> Iterator[FrameBatch]:
    container = open_media(path)
    try:
        stream = _video_stream(container, path)
        _configure_threads(stream, cfg)
        tb = stream.time_base
        if tb is None:
            raise MediaError(path, "video stream has no time base")
        start_ticks = _to_ticks(start_s, tb) if start_s is not None else None
        end_ticks = _to_ticks(end_s, tb) if end_s is not None else None
        stream_start = _stream_start_ticks(stream)
        seeked = seek and start_ticks is not None and start_ticks > (stream_start or 0)
        if seeked and start_ticks is not None:
            try:
                container.seek(start_ticks, stream=stream, backward=True, any_frame=False)
            except av.FFmpegError as exc:
                raise MediaError(path, f"cannot seek to {start_s} s: {one_line_reason(exc)}") from exc
        yield from _decode_loop(container, stream, path, batch_size, start_ticks, end_ticks, stream_start,
                                cfg, seeked, stats)
    finally:
        container.close()


def _decode_loop(
    container: av.container.InputContainer,
    stream: av.video.stream.VideoStream,
    path: Path,
    batch_size: int,
    start_ticks: int | None,
    end_ticks: int | None,
    stream_start: int | None,
    cfg: DecodeConfig,
    seeked: bool,
    stats: DecodeStats,
) -> Iterator[FrameBatch]:
    tb = stream.time_base
    assert tb is not None
    fps = _nominal_fps(stream)
    nominal_dur = max(1, int(round(1.0 / (fps * tb)))) if fps > 0 else 1
    origin = start_ticks if start_ticks is not None else stream_start
    builder: BatchBuilder | None = None
    size: tuple[int, int] | None = None
    max_end: int | None = None
    last_pts: int | None = None
    frames = decode_skipping_bad_packets(container, stream, stats)
    reached_end = False
    while True:
        try:
            frame = next(frames, None)
        except ReadError as exc:
            if builder is not None and (batch := builder.flush()) is not None:
                yield batch
            done = builder.count if builder is not None else 0
            reason = f"read error after {done} frames: {exc}"
            raise TruncatedMediaError(path, reason, done) from exc
        if frame is None:
            break
        pts = frame.pts
        if pts is None:
            raise MediaError(path, "video frame without a presentation timestamp")
        if seeked:
            if start_ticks is not None and pts > start_ticks:
                raise _SeekOvershoot
            seeked = False
        if start_ticks is not None and pts < start_ticks:
            continue
        if end_ticks is not None and pts >= end_ticks:
            reached_end = True
            break
        if builder is None:
            origin = pts if origin is None else origin
            builder = BatchBuilder(batch_size, tb, origin, frame.width, frame.height,
                                    frame_orientation(frame, path, stream.codec_context.name))
            size = (frame.width, frame.height)
        elif (frame.width, frame.height) != size:
            new_size = (frame.width, frame.height)
            raise MediaError(path, f"frame size changed mid-stream from {size} to {new_size}")
        if last_pts is not None and pts <= last_pts:
            zero = origin or 0
            now, before = float((pts - zero) * tb), float((last_pts - zero) * tb)
            index = builder.count + len(builder.pts)  # this frame's index in the clip (0-based)
            raise MediaError(path, f"non-increasing presentation timestamp at frame {index} "
                                   f"({now:.6f} s <= {before:.6f} s of frame {index - 1})")
        last_pts = pts
        builder.add(frame, pts)
        frame_end = pts + max(int(frame.duration or 0), nominal_dur)
        max_end = frame_end if max_end is None else max(max_end, frame_end)
        if builder.full:
            batch = builder.flush()
            assert batch is not None
            yield batch
    if builder is None:
        raise MediaError(path, "no video frames in the requested interval")
    if (batch := builder.flush()) is not None:
        yield batch
    if not reached_end and stream.duration is not None and max_end is not None:
        _check_complete(path, stream, stream_start, end_ticks, max_end, nominal_dur, cfg, builder.count)


def _check_complete(
    path: Path,
    stream: av.video.stream.VideoStream,
    stream_start: int | None,
    end_ticks: int | None,
    max_end: int,
    nominal_dur: int,
    cfg: DecodeConfig,
    decoded: int,
) -> None:
    """Raise TruncatedMediaError when the decoded frames end more than ``truncation_tolerance_frames``
    before the header's duration (or ``end_ticks``); ticks in the stream's time base."""
    tb = stream.time_base
    assert tb is not None and stream.duration is not None
    expected = (stream_start or 0) + int(stream.duration)
    if end_ticks is not None:
        expected = min(expected, end_ticks)
    if expected - max_end > cfg.truncation_tolerance_frames * nominal_dur:
        raise TruncatedMediaError(
            path,
            f"video stream ends at {float(max_end * tb):.3f} s but its header says "
            f"{float(expected * tb):.3f} s (file truncated?)",
            decoded,
        )

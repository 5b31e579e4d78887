"""Packet-by-packet decoding that skips what the decoder rejects (as ``ffmpeg`` does)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import av
import av.container
import av.stream


def one_line_reason(exc: BaseException) -> str:
    """One-line reason from an FFmpeg/OS error (without repeating the file name)."""
    text = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return " ".join(str(text).split())


@dataclass
class DecodeStats:
    """Packets the decoder rejected and that were skipped (filled while decoding)."""

    skipped_packets: int = 0  #: packets the decoder refused (their frames are missing)
    first_error: str | None = None  #: the decoder's message for the first skipped packet

    def summary(self) -> str | None:
        """One line for the log and the metadata, or None when nothing was skipped."""
        if not self.skipped_packets:
            return None
        return f"skipped {self.skipped_packets} undecodable packet(s) (first: {self.first_error})"


class ReadError(Exception):
    """The demuxer cannot read further (the file is cut or unreadable from here on)."""


def decode_skipping_bad_packets(container: av.container.InputContainer, stream: av.stream.Stream,
                                stats: DecodeStats) -> Iterator[Any]:
    """Decode packet by packet: a packet the decoder rejects is counted in ``stats`` and skipped.

    Yields the stream's frames (``av.VideoFrame`` / ``av.AudioFrame``). ``container.decode()`` would end
    the whole stream at the first rejected packet. A demuxer error raises ReadError (nothing after it
    can be read).
    """
    packets = container.demux(stream)
    while True:
        try:
            packet = next(packets, None)
        except av.FFmpegError as exc:
            raise ReadError(one_line_reason(exc)) from exc
        if packet is None:
            return
        try:
            frames = packet.decode()
        except av.FFmpegError as exc:
            stats.skipped_packets += 1
            stats.first_error = stats.first_error or one_line_reason(exc)
            continue
        yield from frames

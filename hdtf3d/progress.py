"""TTY-aware progress for the commands: a live bar for people, plain timed lines for logs.

On a terminal (stderr is a TTY) :class:`Progress` draws a tqdm bar; otherwise (CI logs, ``nohup``, a
pipe) it writes one plain line every ``interval_s`` seconds instead of ``\\r`` updates, e.g.::

    clip_a: 120/250 frames (48%), 24.3 fps, ETA 5 s
    dataset: 3/10 clips, 750 frames, 24.1 fps, ETA 2 min

:meth:`Progress.stage` names what runs after the frame loop (``fit``, ``smooth``, ``write``), so a long
silent phase is never mistaken for a hang.
"""

from __future__ import annotations

import sys
import time
from types import TracebackType
from typing import IO, Any

import click


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class Progress:
    """Progress over ``total`` units (frames, clips) with a frame counter and a stage name.

    Args:
        total: units expected (None: unknown, no percentage or ETA).
        desc: what is being done (clip id, ``dataset``).
        unit: ``"frame"`` (frames are the units) or e.g. ``"clip"`` (frames counted alongside).
        enabled: False: silent.
        tty: draw a bar (default: whether ``stream`` is a terminal).
        interval_s: seconds between plain lines when not a TTY.
        stream: where to write (default stderr).
    """

    def __init__(
        self,
        total: int | None,
        desc: str,
        unit: str = "frame",
        enabled: bool = True,
        tty: bool | None = None,
        interval_s: float = 5.0,
        stream: IO[str] | None = None,
    ) -> None:
        self.total, self.desc, self.unit, self.enabled = total, desc, unit, enabled
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.interval_s = interval_s
        self.done = 0
        self.frames = 0
        self.current_stage: str | None = None
        self.t0 = time.perf_counter()
        self._last_line = self.t0
        self._first: tuple[float, int] | None = None  # (time, frames) at the first update
        self._bar: Any = None
        if enabled and self.tty:
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit=unit, desc=desc, dynamic_ncols=True, file=self.stream)

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(ok=exc_type is None)

    @property
    def fps(self) -> float:
        """Frames per second, measured from the first update on (model loading is not counted)."""
        if self._first is not None and self.frames > self._first[1]:
            t_first, frames_first = self._first
            return (self.frames - frames_first) / max(time.perf_counter() - t_first, 1e-9)
        return self.frames / max(time.perf_counter() - self.t0, 1e-9)

    def line(self) -> str:
        """The plain status line (what a log gets every ``interval_s``)."""
        elapsed = max(time.perf_counter() - self.t0, 1e-9)
        if self.total:
            count = f"{self.done}/{self.total} {self.unit}s ({100 * self.done / self.total:.0f}%)"
        else:
            count = f"{self.done} {self.unit}s"
        parts = [count] if self.unit == "frame" else [count, f"{self.frames} frames"]
        parts.append(f"{self.fps:.1f} fps")
        if self.total and 0 < self.done < self.total:
            rate = self.fps if self.unit == "frame" else self.done / elapsed  # units per second
            parts.append(f"ETA {_duration((self.total - self.done) / max(rate, 1e-9))}")
        return f"{self.desc}: " + ", ".join(parts)

    def update(self, n: int = 1, frames: int | None = None) -> None:
        """``n`` more units done; ``frames`` more frames (default: ``n`` when the unit is frames)."""
        self.done += n
        self.frames += n if frames is None and self.unit == "frame" else (frames or 0)
        if self._first is None:
            self._first = (time.perf_counter(), self.frames)
        if not self.enabled:
            return
        if self._bar is not None:
            if self.unit != "frame":
                self._bar.set_postfix_str(f"{self.frames} frames, {self.fps:.1f} fps", refresh=False)
            self._bar.update(n)
            return
        now = time.perf_counter()
        if now - self._last_line >= self.interval_s:
            self._last_line = now
            click.echo(self.line(), file=self.stream)

    __call__ = update  # a Progress is the ``progress(n)`` callback the pipelines take

    def stage(self, name: str) -> None:
        """Name the stage now running (after the frame loop: fit, smooth, write)."""
        if name == self.current_stage:
            return
        self.current_stage = name
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(name)
        else:
            click.echo(f"{self.desc}: {name} ...", file=self.stream)

    def close(self, ok: bool = True) -> None:
        """Close the bar; in a log, one final line with the totals."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.enabled and ok and self.done:
            elapsed = time.perf_counter() - self.t0
            click.echo(f"{self.line()}, done in {_duration(elapsed)}", file=self.stream)
        self.enabled = False

"""Which stage a clip is in: wall time per named stage, the caller told once per stage, crash records.

:class:`StageTimer` times every stage of ``track_clip`` (decode, perception, encode, fit, smooth, audio,
write). Each entry also calls :func:`enter`: the dataset's per-clip child process installs a listener
(:func:`set_listener`) that writes the name into a shared buffer, so when the child dies (segfault, OOM
kill) its parent still knows where it was. Without a listener :func:`enter` does nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

_listener: Callable[[str], None] | None = None


def set_listener(fn: Callable[[str], None] | None) -> None:
    """Install (or with None remove) the function called with each stage name entered."""
    global _listener
    _listener = fn


def enter(stage: str) -> None:
    """Record that this process now runs ``stage`` (e.g. ``"decode"``, ``"encode"``, ``"write"``)."""
    if _listener is not None:
        _listener(stage)


@dataclass
class StageTimer:
    """Accumulates wall time per named stage (``seconds``).

    ``on_stage(name)`` (when set) hears the first entry of each stage name only: the whole-clip fit
    alternates fit and smooth several times, and a progress line per entry would name them repeatedly.
    """

    seconds: dict[str, float] = field(default_factory=dict)
    on_stage: Callable[[str], None] | None = None
    _announced: set[str] = field(default_factory=set, repr=False)

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        enter(stage)  # the dataset run's crash records name the stage a dead worker was in
        if self.on_stage is not None and stage not in self._announced:
            self._announced.add(stage)
            self.on_stage(stage)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t0

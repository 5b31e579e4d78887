"""Which pipeline stage this process is in, for the dataset orchestrator's crash records.

``pipelines.clip_fit.StageTimer`` (every timed stage of ``track_clip``) and the dataset worker call
:func:`enter`; the dataset's per-clip child process installs a listener that writes the name into a
shared buffer, so when the child dies (segfault, OOM kill) its parent still knows where it was.
Without a listener :func:`enter` does nothing.
"""

from __future__ import annotations

from collections.abc import Callable

_listener: Callable[[str], None] | None = None


def set_listener(fn: Callable[[str], None] | None) -> None:
    """Install (or with None remove) the function called with each stage name entered."""
    global _listener
    _listener = fn


def enter(stage: str) -> None:
    """Record that this process now runs ``stage`` (e.g. ``"decode"``, ``"encode"``, ``"write"``)."""
    if _listener is not None:
        _listener(stage)

"""Validation problems: one record per (file, column, frame, reason), collected with a per-check cap."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

MAX_FRAMES_PER_CHECK = 20  # frames listed one by one per (file, column, reason); the rest are counted


@dataclass(frozen=True)
class Problem:
    """One problem found by validation.

    Attributes:
        file: file name inside the shard directory ("." for the directory itself).
        column: column name (or ``metadata.<key>``, ``<clip_id>.<key>`` for manifest entries); None if n/a.
        frame: row number (equal to frame_index in a valid shard); None if not frame-specific.
        reason: what is wrong, one line.
    """

    file: str
    column: str | None
    frame: int | None
    reason: str

    def __str__(self) -> str:
        parts = [self.file]
        if self.column is not None:
            parts.append(self.column)
        if self.frame is not None:
            parts.append(f"frame {self.frame}")
        parts.append(self.reason)
        return ": ".join(parts)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class Problems:
    """Collects problems for one file; frame-level checks list at most ``max_frames`` frames each."""

    def __init__(self, file: str, max_frames: int = MAX_FRAMES_PER_CHECK) -> None:
        self.file = file
        self.max_frames = max_frames
        self.items: list[Problem] = []

    def add(self, column: str | None, reason: str, frame: int | None = None) -> None:
        self.items.append(Problem(self.file, column, frame, reason))

    def add_frames(self, column: str | None, frames: Iterable[int] | np.ndarray, reason: str) -> None:
        """One problem per frame in ``frames`` (row numbers), capped; the overflow becomes one counted one."""
        rows = [int(f) for f in frames]
        limit = len(rows) if self.max_frames <= 0 else self.max_frames
        for frame in rows[:limit]:
            self.add(column, reason, frame)
        if len(rows) > limit:
            self.add(column, f"{reason} ({len(rows) - limit} more frames not listed, {len(rows)} in total)")

    def add_mask(self, column: str | None, mask: np.ndarray, reason: str) -> None:
        """``add_frames`` for the rows where the boolean ``mask (N,)`` is true."""
        self.add_frames(column, np.flatnonzero(mask), reason)

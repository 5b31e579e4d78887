"""Fixtures for the perception tests: loaded models (once per session) and decoded real frames."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import av
import numpy as np
import pytest

from hdtf3d.perception import PerceptionModels
from hdtf3d.types import FrameBatch


@pytest.fixture(scope="session")
def models() -> PerceptionModels:
    return PerceptionModels.bundled()


def _read_frames(path: Path, count: int) -> FrameBatch:
    """First ``count`` frames of a video (or the one image) as a FrameBatch (PyAV decode)."""
    with av.open(str(path)) as container:
        decoded = zip(range(count), container.decode(video=0), strict=False)
        images = [f.to_ndarray(format="rgb24") for _, f in decoded]
    n = len(images)
    return FrameBatch(np.stack(images), np.arange(n) / 25.0, np.arange(n, dtype=np.int64))


@pytest.fixture(scope="session")
def read_frames() -> Callable[[Path, int], FrameBatch]:
    """``read_frames(path, count)`` (conftest modules are not importable by name)."""
    return _read_frames

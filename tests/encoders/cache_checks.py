"""Checks shared by the tests of the two compiled-model caches (onnxruntime's and OpenVINO's)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np


def assert_a_damaged_file_is_remade(cache: Path, pattern: str,
                                    outputs: Callable[[np.ndarray], dict[str, np.ndarray]]) -> None:
    """After a first session has cached its model in ``cache`` (one file matching ``pattern``), that
    file damaged: the next session gives the same outputs and the file is written again."""
    images = np.zeros((1, 3, 224, 224), dtype=np.float32)
    expected = outputs(images)
    (saved,) = cache.glob(pattern)
    saved.write_bytes(b"not a cached model")
    assert all(np.array_equal(v, expected[k]) for k, v in outputs(images).items())
    assert saved.stat().st_size > 1000  # remade

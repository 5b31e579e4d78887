"""The thread budget reaches every loaded BLAS (numpy's, scipy's, OpenCV's), also after import."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import scipy.linalg  # noqa: F401 - loads scipy's own OpenBLAS
from threadpoolctl import threadpool_info

from hdtf3d import threads


def _blas_threads() -> dict[str, int]:
    return {d["filepath"]: d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}


@pytest.fixture
def restore_budget() -> Iterator[None]:
    before = threads.current()
    yield
    threads.apply(before)


def test_apply_sets_blas_threads_after_numpy_was_imported(restore_budget: None) -> None:
    assert len(_blas_threads()) >= 2  # numpy's and scipy's OpenBLAS at least
    threads.apply(threads.ThreadBudget(intra_op=1))
    assert set(_blas_threads().values()) == {1}
    threads.apply(threads.ThreadBudget(intra_op=2))
    assert set(_blas_threads().values()) == {2}


def test_single_thread_blas_limits_every_library_and_restores(restore_budget: None) -> None:
    threads.apply(threads.ThreadBudget(intra_op=2))
    with threads.single_thread_blas():
        assert set(_blas_threads().values()) == {1}
        a = np.ones((64, 64))
        assert (a @ a == 64.0).all()
    assert set(_blas_threads().values()) == {2}

"""The thread budget reaches every loaded BLAS (numpy's, scipy's, OpenCV's), also after import."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Iterator
from pathlib import Path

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


def _unloaded_extension() -> str:
    """A standard-library extension module (a shared object of its own) not imported yet."""
    import importlib.util

    for name in ("_bz2", "_lzma", "_curses", "mmap", "_dbm", "_gdbm", "_tkinter", "xxlimited", "_testbuffer"):
        spec = None if name in sys.modules else importlib.util.find_spec(name)
        if spec is not None and str(spec.origin).endswith(".so"):
            return name
    pytest.skip("no unloaded standard-library extension module to load")


def test_the_blas_controller_is_rescanned_only_when_a_shared_object_was_loaded(tmp_path: Path,
                                                                               monkeypatch: pytest.MonkeyPatch
                                                                               ) -> None:  # fmt: skip
    first = threads._controller()
    (tmp_path / "hdtf3d_pure_probe.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.import_module("hdtf3d_pure_probe")  # a Python module only: no new library, no rescan
    assert threads._controller() is first
    before = threads._loaded_objects()
    importlib.import_module(_unloaded_extension())  # one more shared object: a BLAS could have come
    assert threads._loaded_objects() > before
    assert threads._controller() is not first

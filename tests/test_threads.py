"""The thread budget reaches every loaded BLAS (numpy's, scipy's, OpenCV's), also after import."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import textwrap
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


# A thread counting shared objects while the main thread loads extension modules (fresh copies of one,
# each a new dlopen). The first counter (dl_iterate_phdr with a Python callback) hung here at once: the
# callback waits for the GIL under the loader lock, the importing thread holds the GIL in dlopen.
_HAMMER = textwrap.dedent("""
    import importlib.util, shutil, sys, tempfile, threading, time
    from pathlib import Path
    from hdtf3d import threads

    origin = Path(sys.argv[1])
    stop = threading.Event()
    counts = []

    def hammer():
        while not stop.is_set():
            counts.append(threads._loaded_objects())

    with tempfile.TemporaryDirectory() as tmp:
        copies = []
        for i in range(300):  # made first: the loads below then follow each other at once
            copies.append(Path(tmp) / str(i) / origin.name)
            copies[-1].parent.mkdir()
            shutil.copy(origin, copies[-1])
        before = threads._loaded_objects()
        worker = threading.Thread(target=hammer, daemon=True)
        worker.start()
        while not counts:  # counting from now on
            time.sleep(0.001)
        for copy in copies:
            spec = importlib.util.spec_from_file_location(sys.argv[2], copy)
            importlib.util.module_from_spec(spec)  # dlopen (its init function runs; not executed)
    stop.set()
    worker.join()
    assert threads._loaded_objects() > before  # the loads were seen
    print("loaded", len(copies), "counted", len(counts))
""")


def test_counting_shared_objects_never_deadlocks_with_an_import_in_another_thread(tmp_path: Path) -> None:
    import importlib.util

    name = _unloaded_extension()
    spec = importlib.util.find_spec(name)
    assert spec is not None and spec.origin
    argv = [sys.executable, "-c", _HAMMER, spec.origin, name]
    env = {**os.environ, "PYTHONPATH": str(Path(threads.__file__).parents[1])}
    try:
        res = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("the shared-object counter deadlocked with a concurrent extension-module load")
    assert res.returncode == 0, res.stderr
    assert "loaded" in res.stdout


def test_the_counter_falls_back_when_proc_cannot_be_read(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:  # fmt: skip
    if not os.path.exists("/proc/self/status"):
        pytest.skip("no /proc (not Linux)")
    assert threads._make_counter() is threads._library_code_kb and threads._library_code_kb() > 0
    (tmp_path / "status").write_bytes(b"Name:\tpython\nVmRSS:\t  100 kB\n")  # no VmLib line (a sandbox)
    monkeypatch.setattr(threads, "_STATUS", str(tmp_path / "status"))
    counter = threads._make_counter()
    assert counter is threads._count_map_files and counter() > 0
    monkeypatch.setattr(threads, "_STATUS", "/nonexistent/status")
    monkeypatch.setattr(threads, "_MAP_FILES", "/nonexistent/map_files")
    assert threads._make_counter()() == len(sys.modules)  # no /proc (macOS): any import may rescan


def test_prefetch_runs_meanwhile_while_the_producer_makes_the_first_item() -> None:
    import threading

    started = threading.Event()
    seen: list[bool] = []

    def items() -> Iterator[int]:
        started.set()
        yield from range(3)

    def meanwhile() -> None:  # returns only once the producer has started: it runs beside it
        seen.append(started.wait(timeout=10))

    assert list(threads.prefetch(items(), meanwhile=meanwhile)) == [0, 1, 2]
    assert seen == [True]


def test_prefetch_meanwhile_error_stops_the_producer() -> None:
    import threading

    made: list[int] = []
    stopped = threading.Event()

    def items() -> Iterator[int]:
        try:
            for k in range(1000):
                made.append(k)
                yield k
        finally:
            stopped.set()

    def meanwhile() -> None:
        raise ValueError("face model: corrupt")

    with pytest.raises(ValueError, match="face model: corrupt"):
        list(threads.prefetch(items(), meanwhile=meanwhile))
    assert stopped.wait(timeout=10)  # the producer's generator was closed, not left running
    assert len(made) <= 3  # depth 1: at most one queued and one being made when it stopped

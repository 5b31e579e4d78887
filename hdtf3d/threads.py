"""The one place that decides how many threads each runtime may use in this process.

N dataset workers on C cores each get ``max(1, C // N)`` threads for onnxruntime, LiteRT, BLAS,
OpenCV and torch, so workers never oversubscribe the machine.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    from threadpoolctl import ThreadpoolController

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class ThreadBudget:
    """Threads granted to one process."""

    intra_op: int = 1  #: threads per inference session (onnxruntime intra-op, LiteRT, torch)


_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def usable_cores() -> int:
    """Cores this process may run on (CPU affinity, e.g. under Slurm or taskset), not all the machine's."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


_current = ThreadBudget(intra_op=usable_cores())


def budget_for_workers(workers: int, cores: int | None = None) -> ThreadBudget:
    """Split ``cores`` (default: this machine's) evenly over ``workers`` processes."""
    cores = cores or usable_cores()
    return ThreadBudget(intra_op=max(1, cores // max(1, workers)))


def apply(budget: ThreadBudget) -> ThreadBudget:
    """Apply a budget to this process (BLAS env vars, and the thread count of every BLAS already loaded
    (threadpoolctl); OpenCV; torch if imported); returns it.

    Call it before importing heavy runtimes; sessions created later read ``current()``.
    """
    global _current
    for var in _ENV_VARS:
        os.environ[var] = str(budget.intra_op)
    if "numpy" in sys.modules:  # a BLAS already loaded read its env var at load time: set it directly
        _controller().limit(limits=budget.intra_op, user_api="blas")
    try:
        import cv2

        cv2.setNumThreads(budget.intra_op)
    except ImportError:  # pragma: no cover - opencv is a hard dependency
        pass
    torch = sys.modules.get("torch")  # only when already imported: importing torch costs seconds
    if torch is not None:
        torch.set_num_threads(budget.intra_op)
    _current = budget
    return budget


def current() -> ThreadBudget:
    """The budget in force (what inference sessions should use)."""
    return _current


@dataclass(frozen=True)
class OverlapBudget:
    """How one process's budget is split between two overlapped stages (``split_for_overlap``)."""

    producer: int  #: threads of the stage running ahead (decode + perception in ``track``)
    consumer: int  #: threads of the heavy stage (the encoders)


def split_for_overlap(budget: ThreadBudget, producer_share: float = 0.25) -> OverlapBudget:
    """Split ``budget.intra_op`` threads: the producer gets ``max(1, round(share * n))``, the consumer
    the rest, except that below 2 threads left the consumer keeps all ``n`` (the producer's thread then
    shares a core: on 2 cores that beats 1 + 1, which halves the encoders' speed)."""
    n = max(1, budget.intra_op)
    producer = max(1, round(producer_share * n))
    consumer = n - producer if n - producer >= 2 else n
    return OverlapBudget(producer=producer, consumer=consumer)


def map_ordered(fn: Callable[[T], R], items: Sequence[T], workers: int | None = None) -> list[R]:
    """``[fn(x) for x in items]`` on up to ``workers`` threads (default ``current().intra_op``), in
    order; the first exception is re-raised. For numpy work that releases the GIL (batched linear
    algebra): each item's result must not depend on which thread ran it. BLAS runs at one thread
    meanwhile (``single_thread_blas``), however many threads map: n threads do not each start n BLAS
    threads, and a multi-threaded BLAS call (whose rounding depends on its thread count) never runs,
    so the results do not depend on the thread budget."""
    n = min(len(items), workers or current().intra_op)
    with single_thread_blas():
        if n <= 1:
            return [fn(x) for x in items]
        with ThreadPoolExecutor(max_workers=n, thread_name_prefix="hdtf3d-map") as pool:
            return list(pool.map(fn, items))


_blas: dict[int, object] = {}  # threadpoolctl controller by _loaded_objects() (a scan costs ~2-8 ms)
_counter: list[Callable[[], int]] = []  # the shared-object counter, made on first use
_STATUS = "/proc/self/status"  # its VmLib line: kB of shared-library code mapped (Linux)
_MAP_FILES = "/proc/self/map_files"  # one entry per file-backed mapping of this process (Linux)


def _loaded_objects() -> int:
    """A number that changes when a shared object is loaded (~20 us): a BLAS comes into the process as
    one (numpy's, scipy's and OpenCV's OpenBLAS each bring their own), however it is loaded (an
    extension module's dependency, ctypes).

    On Linux, the kB of shared-library code this process maps (``VmLib`` in ``/proc/self/status``, a
    counter the kernel keeps: each shared object maps at least a page of code); where that line is
    missing or 0, the count of file-backed mappings (``/proc/self/map_files``, ~0.3-1.3 ms). Both are
    the kernel's view, read without the dynamic loader's lock. Not ``dl_iterate_phdr``: it holds that
    lock while it calls its callback, and a Python callback needs the GIL, which another thread may
    hold while it waits in ``dlopen`` for the lock (importing an extension module): a deadlock. Other
    executable mappings (a JIT's) change the number too: one needless rescan. A shared object unloaded
    and another of the same code size loaded keep it: rare, extension modules are never unloaded.
    Elsewhere (no ``/proc``), ``len(sys.modules)``: any import may have brought one."""
    if not _counter:
        _counter.append(_make_counter())
    return _counter[0]()


def _library_code_kb() -> int:
    with open(_STATUS, "rb") as fh:
        status = fh.read()
    start = status.index(b"\nVmLib:") + 7
    return int(status[start : status.index(b"kB", start)])


def _count_map_files() -> int:
    return len(os.listdir(_MAP_FILES))


def _make_counter() -> Callable[[], int]:
    for count in (_library_code_kb, _count_map_files):
        try:
            if count() > 0:
                return count
        except (OSError, ValueError):  # no such file or line (not Linux, a sandbox's /proc)
            continue
    return lambda: len(sys.modules)


def _controller() -> ThreadpoolController:
    """A threadpoolctl controller of the BLAS libraries loaded now; rescanned when shared objects were
    loaded since (numpy, scipy and OpenCV each bring their own OpenBLAS: one made before scipy was
    imported would not limit scipy's), not when only Python modules were imported."""
    from threadpoolctl import ThreadpoolController

    key = _loaded_objects()
    if key not in _blas:
        _blas.clear()
        _blas[key] = ThreadpoolController()
    controller = _blas[key]
    assert isinstance(controller, ThreadpoolController)
    return controller


@contextmanager
def single_thread_blas() -> Iterator[None]:
    """Every loaded BLAS (numpy's, scipy's, OpenCV's OpenBLAS / MKL) at one thread inside the block,
    process-wide (threadpoolctl); the previous thread counts are restored after it."""
    with _controller().limit(limits=1, user_api="blas"):
        yield


_DONE = object()


class _Failed:
    def __init__(self, error: BaseException) -> None:
        self.error = error


def prefetch(
    items: Iterable[T],
    depth: int = 1,
    name: str = "hdtf3d-prefetch",
    meanwhile: Callable[[], object] | None = None,
) -> Iterator[T]:
    """Yield ``items`` in order while a background thread computes up to ``depth`` items ahead.

    The producer's exception is re-raised here at the same position (after every earlier item), and
    leaving the loop early (break, or an exception in the consumer) stops the producer: at most
    ``depth + 2`` items are alive at once (one being made, ``depth`` queued, one being used).
    ``meanwhile()``: run once in this thread right after the producer started, before the first item
    is awaited (work the consumer needs later, done while the producer makes the first item); its
    exception stops the producer and is raised here.
    """
    box: queue.Queue[object] = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                box.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in items:
                if not put(item):
                    return
            put(_DONE)
        except BaseException as err:  # noqa: BLE001 - handed to the consumer thread
            put(_Failed(err))

    thread = threading.Thread(target=work, name=name, daemon=True)
    thread.start()
    try:
        if meanwhile is not None:
            meanwhile()
        while True:
            item = box.get()
            if item is _DONE:
                return
            if isinstance(item, _Failed):
                raise item.error
            yield item  # type: ignore[misc]
    finally:
        stop.set()
        thread.join()

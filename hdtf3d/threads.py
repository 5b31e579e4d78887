"""The one place that decides how many threads each runtime may use in this process.

N dataset workers on C cores each get ``max(1, C // N)`` threads for onnxruntime, LiteRT, BLAS,
OpenCV and torch, so workers never oversubscribe the machine.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass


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
    """Apply a budget to this process (BLAS env vars, OpenCV, torch if imported); returns it.

    Call it before importing heavy runtimes; sessions created later read ``current()``.
    """
    global _current
    for var in _ENV_VARS:
        os.environ[var] = str(budget.intra_op)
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

"""Execution backends of ``hdtf3d dataset``: joblib's loky process pool (local) or Ray tasks (cluster).

Both take opaque pickled payloads, run ``fn(payload) -> dict`` once per task with the thread budget applied
in the worker *before* ``fn`` unpickles anything (so heavy runtimes start with the right thread counts), and
yield ``(key, outcome)`` in completion order. ``fn`` catches its own exceptions; what still escapes — the
worker process dying, or an error outside ``fn`` — is yielded as ``{"ok": False, "crash": {...}}``.

loky: at most ``workers`` tasks in flight. When a worker dies the pool breaks; the clips that were in flight
are then rerun one at a time in a fresh single-worker pool, so only the clip that kills its process is
reported as crashed, and the remaining clips continue in a new full pool.

Ray: tasks with ``num_cpus = budget.intra_op`` and no retries, at most ``workers`` in flight; a crashed
task fails on its own. ``address=None`` starts (or joins) a local instance, ``"auto"`` joins the cluster
started by ``ray start --head`` on this machine, ``"ray://host:10001"`` a remote one. The output folder
must be on a file system every node sees.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from typing import Any

from hdtf3d import threads
from hdtf3d.errors import require
from hdtf3d.threads import ThreadBudget

TaskFn = Callable[[bytes], dict[str, Any]]
Outcome = tuple[str, dict[str, Any]]
_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


@dataclass(frozen=True)
class Task:
    """One unit of work: a key (the clip id) and its pickled arguments."""

    key: str
    payload: bytes


def _crash(err: BaseException) -> dict[str, Any]:
    return {"ok": False, "crash": {"error": type(err).__name__, "message": str(err) or repr(err)}}


def init_worker(intra_op: int) -> None:
    """Worker initializer: apply the thread budget before any task imports a runtime."""
    threads.apply(ThreadBudget(intra_op=intra_op))


def run_in_worker(fn: TaskFn, intra_op: int, payload: bytes) -> dict[str, Any]:
    """Apply the budget (idempotent, cheap once done) then run ``fn`` (the Ray entry point)."""
    if threads.current().intra_op != intra_op:
        init_worker(intra_op)
    return fn(payload)


def _executor(workers: int, budget: ThreadBudget) -> Any:
    from joblib.externals.loky import get_reusable_executor

    env = {var: str(budget.intra_op) for var in _THREAD_ENV}
    return get_reusable_executor(
        max_workers=workers, initializer=init_worker, initargs=(budget.intra_op,), env=env, reuse=True
    )


def _run_loky(tasks: list[Task], fn: TaskFn, workers: int, budget: ThreadBudget) -> Iterator[Outcome]:
    from joblib.externals.loky.process_executor import BrokenProcessPool

    pending = deque(tasks)
    suspects: list[Task] = []
    while pending or suspects:
        for task in suspects:  # rerun each clip that was in flight when a worker died, alone
            try:
                yield task.key, _executor(1, budget).submit(fn, task.payload).result()
            except BrokenProcessPool as err:
                yield task.key, _crash(err)
        suspects = []
        executor = _executor(workers, budget)
        inflight: dict[Future[dict[str, Any]], Task] = {}
        try:
            while pending or inflight:
                while pending and len(inflight) < workers:
                    task = pending.popleft()
                    inflight[executor.submit(fn, task.payload)] = task
                done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=lambda f: inflight[f].key):
                    task = inflight[fut]
                    try:
                        outcome = fut.result()
                    except BrokenProcessPool:
                        raise
                    except Exception as err:  # e.g. the payload could not be unpickled
                        outcome = _crash(err)
                    del inflight[fut]
                    yield task.key, outcome
        except BrokenProcessPool:
            suspects = sorted(inflight.values(), key=lambda t: t.key)


def _run_ray(
    tasks: list[Task], fn: TaskFn, workers: int, budget: ThreadBudget, address: str | None
) -> Iterator[Outcome]:
    ray = require("ray", extra="ray")
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": {var: str(budget.intra_op) for var in _THREAD_ENV}})
    remote = ray.remote(num_cpus=budget.intra_op, max_retries=0)(run_in_worker)
    pending = deque(tasks)
    inflight: dict[Any, Task] = {}
    while pending or inflight:
        while pending and len(inflight) < workers:
            task = pending.popleft()
            inflight[remote.remote(fn, budget.intra_op, task.payload)] = task
        done, _ = ray.wait(list(inflight), num_returns=1)
        for ref in done:
            task = inflight.pop(ref)
            try:
                yield task.key, ray.get(ref)
            except Exception as err:  # RayTaskError / WorkerCrashedError: this task only
                yield task.key, _crash(err)


def run_tasks(
    tasks: list[Task],
    fn: TaskFn,
    backend: str,
    workers: int,
    budget: ThreadBudget,
    ray_address: str | None = None,
) -> Iterator[Outcome]:
    """Run ``fn`` over ``tasks`` on "loky" or "ray"; yields ``(key, outcome)`` as they finish."""
    if not tasks:
        return iter(())
    if backend == "ray":
        return _run_ray(tasks, fn, workers, budget, ray_address)
    return _run_loky(tasks, fn, workers, budget)

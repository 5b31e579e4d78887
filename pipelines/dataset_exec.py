"""Execution backends of ``hdtf3d dataset``: joblib's loky process pool (local) or Ray tasks (cluster).

Both take opaque pickled payloads (one per task, plus one ``shared`` blob for all: the config and assets,
sent once to Ray's object store) and yield ``(key, outcome)`` in completion order, at most ``workers``
tasks in flight. In a worker the thread budget is applied first, then the clip runs in its own child
process (:mod:`pipelines.dataset_child`), so a clip that segfaults or is OOM-killed is reported with its
signal and stage and the worker lives on. ``fn`` catches its own exceptions (application errors such as
an undecodable video come back as data and are never retried).

System failures are retried, each time in a fresh process, up to ``max_retries`` times: a clip's child
process dying, a loky worker dying (the tasks it had in flight), a Ray worker or node lost (the task is
resubmitted and Ray places it on a node that is alive). When the retries are used up the outcome is
``{"ok": False, "crash": {...}}`` with the signal and stage of the last attempt. Every final outcome
carries ``attempts``.

Ray: each task asks for ``num_cpus`` = the thread budget (the cluster's CPUs split over ``workers``, at
most one node's CPUs) and ``num_gpus`` = ``gpus_per_worker`` (fractional values let several workers share
one GPU; Ray sets ``CUDA_VISIBLE_DEVICES`` for each task). ``address=None`` starts a new local instance,
``"auto"`` joins the cluster of ``ray start`` on this machine, ``"HOST:6379"`` or ``"ray://HOST:10001"``
a remote one. The output folder must be on a file system every node sees at the same path.

``inline`` (benchmarks and debugging only, not offered by the CLI) runs every task in this process,
without a child process, retries or thread budget.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from typing import Any

from hdtf3d import interrupts, threads
from hdtf3d.errors import require
from hdtf3d.threads import ThreadBudget, budget_for_workers
from pipelines.dataset_child import run_isolated, stop_clip_processes

TaskFn = Callable[[bytes, bytes], dict[str, Any]]
Outcome = tuple[str, dict[str, Any]]
_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


@dataclass(frozen=True)
class Task:
    """One unit of work: a key (the clip id) and its pickled arguments."""

    key: str
    payload: bytes


@dataclass(frozen=True)
class ExecOptions:
    """How tasks are executed."""

    backend: str = "loky"  #: "loky", "ray" or "inline"
    workers: int = 1  #: tasks in flight (loky processes, or Ray tasks over the cluster)
    max_retries: int = 2  #: extra attempts after a system failure (worker/node died); 0: none
    ray_address: str | None = None  #: Ray cluster address (None: a local instance)
    gpus_per_worker: float = 0.0  #: Ray ``num_gpus`` per task (fractional: workers share a GPU)
    preload: tuple[str, ...] = ()  #: modules each worker's forkserver imports once (the track module)


def _crash(err: BaseException, system: bool, stage: str | None = None) -> dict[str, Any]:
    message = str(err).strip().splitlines()[0] if str(err).strip() else repr(err)
    crash = {"error": type(err).__name__, "signal": None, "stage": stage, "message": message}
    return {"ok": False, "crash": crash, "system": system}


def init_worker(intra_op: int) -> None:
    """Worker initializer: apply the thread budget before any task imports a runtime."""
    threads.apply(ThreadBudget(intra_op=intra_op))


def init_pool_worker(intra_op: int) -> None:
    """loky worker initializer: the thread budget, and SIGINT / SIGTERM ignored (a Ctrl-C reaches the
    whole process group; the parent stops the pool and its clip processes itself, without tracebacks)."""
    interrupts.ignore()
    init_worker(intra_op)


def run_in_worker(
    fn: TaskFn, intra_op: int, payload: bytes, shared: bytes, preload: tuple[str, ...]
) -> dict[str, Any]:
    """Worker entry point: apply the budget (its env vars reach the forkserver), run the clip isolated."""
    if threads.current().intra_op != intra_op:
        init_worker(intra_op)
    outcome = run_isolated(fn, payload, shared, intra_op, list(preload))
    if "crash" in outcome:
        outcome["system"] = True  # the clip's own process died: a system failure, retried
    return outcome


class _Queue:
    """Pending tasks with their attempt numbers; decides what a finished attempt means."""

    def __init__(self, tasks: list[Task], max_retries: int) -> None:
        self.pending: deque[tuple[Task, int]] = deque((t, 1) for t in tasks)
        self.max_retries = max_retries

    def __bool__(self) -> bool:
        return bool(self.pending)

    def pop(self) -> tuple[Task, int]:
        return self.pending.popleft()

    def settle(self, task: Task, attempt: int, outcome: dict[str, Any]) -> Outcome | None:
        """The final ``(key, outcome)``, or None when a system failure was queued for another attempt."""
        system = bool(outcome.pop("system", False))
        if "crash" in outcome and system and attempt <= self.max_retries:
            self.pending.append((task, attempt + 1))
            return None
        return task.key, {**outcome, "attempts": attempt}


def _executor(workers: int, budget: ThreadBudget) -> Any:
    from joblib.externals.loky import get_reusable_executor

    env = {var: str(budget.intra_op) for var in _THREAD_ENV}
    return get_reusable_executor(
        max_workers=workers, initializer=init_pool_worker, initargs=(budget.intra_op,), env=env, reuse=True
    )


def _stop_pool(executor: Any) -> None:
    """Ctrl-C / SIGTERM / the consumer stopped: clip processes first (they clean up), then the workers."""
    stop_clip_processes()
    executor.shutdown(wait=True, kill_workers=True)


def _run_loky(tasks: list[Task], fn: TaskFn, shared: bytes, opts: ExecOptions) -> Iterator[Outcome]:
    pool: list[Any] = []  # the executor in use (a fresh one after a worker died)
    try:
        yield from _loky_loop(tasks, fn, shared, opts, pool)
    except BaseException:  # Interrupted, GeneratorExit (the consumer stopped), anything else
        if pool:
            _stop_pool(pool[-1])
        raise


def _loky_loop(tasks: list[Task], fn: TaskFn, shared: bytes, opts: ExecOptions, pool: list[Any]
               ) -> Iterator[Outcome]:  # fmt: skip
    from joblib.externals.loky.process_executor import BrokenProcessPool

    budget = budget_for_workers(opts.workers)
    queue = _Queue(tasks, opts.max_retries)
    inflight: dict[Future[dict[str, Any]], tuple[Task, int]] = {}
    while queue or inflight:
        executor = _executor(opts.workers, budget)  # a fresh pool after a worker died
        pool.append(executor)
        try:
            while queue or inflight:
                while queue and len(inflight) < opts.workers:
                    task, attempt = queue.pop()
                    fut = executor.submit(run_in_worker, fn, budget.intra_op, task.payload, shared,
                                          opts.preload)  # fmt: skip
                    inflight[fut] = (task, attempt)
                done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=lambda f: inflight[f][0].key):
                    try:
                        outcome = fut.result()
                    except BrokenProcessPool:
                        raise
                    except Exception as err:  # e.g. the payload could not be unpickled: not retried
                        outcome = _crash(err, system=False)
                    task, attempt = inflight.pop(fut)
                    final = queue.settle(task, attempt, outcome)
                    if final is not None:
                        yield final
        except BrokenProcessPool as err:  # a worker process itself died: its tasks get another attempt
            for task, attempt in sorted(inflight.values(), key=lambda ta: ta[0].key):
                final = queue.settle(task, attempt, _crash(err, system=True))
                if final is not None:
                    yield final
            inflight.clear()


def ray_budget(nodes: list[dict[str, Any]], workers: int) -> ThreadBudget:
    """CPUs per Ray task: the alive nodes' CPUs split over ``workers``, at most one node's CPUs."""
    cpus = [int(n.get("Resources", {}).get("CPU", 0)) for n in nodes if n.get("Alive")]
    if not cpus or max(cpus) < 1:
        return ThreadBudget(intra_op=1)
    return ThreadBudget(intra_op=max(1, min(max(cpus), sum(cpus) // max(1, workers))))


def _run_ray(tasks: list[Task], fn: TaskFn, shared: bytes, opts: ExecOptions) -> Iterator[Outcome]:
    ray = require("ray", extra="ray")
    started = not ray.is_initialized()
    if started:
        # None: a new local instance ("local"), never a stale cluster recorded in /tmp/ray
        with interrupts.kept():  # ray.init's own SIGTERM handler would exit 15 and leave clips running
            ray.init(address=opts.ray_address or "local", include_dashboard=False, log_to_driver=False)
    try:
        budget = ray_budget(ray.nodes(), opts.workers)
        remote = ray.remote(run_in_worker).options(
            num_cpus=budget.intra_op, num_gpus=opts.gpus_per_worker, max_retries=0
        )
        shared_ref = ray.put(shared)  # once for all tasks (Ray passes the value to each)
        queue = _Queue(tasks, opts.max_retries)
        inflight: dict[Any, tuple[Task, int]] = {}
        while queue or inflight:
            while queue and len(inflight) < opts.workers:
                task, attempt = queue.pop()
                ref = remote.remote(fn, budget.intra_op, task.payload, shared_ref, opts.preload)
                inflight[ref] = (task, attempt)
            # a timeout, so that a Ctrl-C / SIGTERM is handled within 0.2 s: Python runs its signal handler
            # only once ray.wait returns, and without one that is when a whole clip has finished
            done, _ = ray.wait(list(inflight), num_returns=1, timeout=0.2)
            for ref in done:
                task, attempt = inflight.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayTaskError as err:  # raised by the task itself: not retried
                    outcome = _crash(err, system=False)
                except ray.exceptions.RayError as err:  # worker or node lost: another attempt
                    outcome = _crash(err, system=True)
                final = queue.settle(task, attempt, outcome)
                if final is not None:
                    yield final
    except BaseException:  # Interrupted, GeneratorExit: stop local clip processes before the workers
        stop_clip_processes()
        raise
    finally:
        if started:
            ray.shutdown()


def _run_inline(tasks: list[Task], fn: TaskFn, shared: bytes) -> Iterator[Outcome]:
    for task in tasks:
        yield task.key, {**fn(task.payload, shared), "attempts": 1}


def run_tasks(tasks: list[Task], fn: TaskFn, opts: ExecOptions, shared: bytes = b"") -> Iterator[Outcome]:
    """Run ``fn(payload, shared)`` over ``tasks`` as ``opts`` says; yields ``(key, outcome)`` as they
    finish."""
    if not tasks:
        return iter(())
    if opts.backend == "ray":
        return _run_ray(tasks, fn, shared, opts)
    if opts.backend == "inline":
        return _run_inline(tasks, fn, shared)
    return _run_loky(tasks, fn, shared, opts)

"""One child process per clip: a clip that kills its process is reported with the signal and the stage.

A dataset worker (loky process or Ray task) never runs a clip in its own process. It asks a forkserver
(started once per worker, with the track module preloaded, so a child starts in milliseconds instead of
re-importing the runtimes) for a child per clip. The child applies the thread budget, writes the name of
each pipeline stage it enters (``hdtf3d.stage_timer``) into a small shared buffer, and sends its outcome
through a pipe. The parent waits for it:

- outcome received: the outcome (success, or an application error reported as data);
- otherwise the child died: ``{"ok": False, "crash": {"signal": "SIGSEGV", "stage": "decode", ...}}``,
  with the exact signal from the exit status and the last stage the child entered.

Cost per clip: one fork plus loading the models (the per-process model cache starts empty in each child;
about 0.6 s for the demo encoders on 2 cores). The child is killed when its forkserver dies (Linux
``PR_SET_PDEATHSIG``), and the forkserver exits with the worker, so a lost worker leaves no clip running.

Signals: the child handles SIGINT / SIGTERM like the CLI (:mod:`hdtf3d.interrupts`: staging and temp
files removed, nothing published, exit 130 / 143 without a traceback). Its process name is
``hdtf3d-clip``, so the ``dataset`` parent can find and stop every clip process on Ctrl-C or SIGTERM
(:func:`stop_clip_processes`) before it kills the pool.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

TaskFn = Callable[[bytes, bytes], dict[str, Any]]
_STAGE_BYTES = 48
_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15
CLIP_PROCESS_NAME = "hdtf3d-clip"  #: /proc/<pid>/comm of a clip process (found by stop_clip_processes)


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when its parent (the forkserver) exits, and name it
    :data:`CLIP_PROCESS_NAME`. Elsewhere: nothing."""
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    libc.prctl(_PR_SET_NAME, CLIP_PROCESS_NAME.encode(), 0, 0, 0)


def _child(fn: TaskFn, payload: bytes, shared: bytes, intra_op: int, conn: Any, stage_buf: Any) -> None:
    from hdtf3d import interrupts, stage_timer, threads

    interrupts.install()  # SIGINT / SIGTERM: the clip's staging and temp files are removed, then exit
    _die_with_parent()

    def mark(stage: str) -> None:
        stage_buf.value = stage.encode()[: _STAGE_BYTES - 1]

    stage_timer.set_listener(mark)
    stage_timer.enter("start")
    try:
        threads.apply(threads.ThreadBudget(intra_op=intra_op))  # before the task imports a runtime
        result = fn(payload, shared)
        interrupts.check()  # a signal whose exception was lost (a finalizer) still stops the clip here
        conn.send(result)
        conn.close()
    except interrupts.Interrupted as err:  # quietly: no traceback from multiprocessing
        sys.exit(err.exit_code)


def _proc_table() -> dict[int, tuple[int, str, str]]:
    """pid -> (parent pid, comm, state) of every process, from /proc (Linux; empty elsewhere)."""
    table: dict[int, tuple[int, str, str]] = {}
    for entry in os.listdir("/proc") if os.path.isdir("/proc") else ():
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as fh:
                stat = fh.read().decode(errors="replace")
        except OSError:
            continue
        comm = stat[stat.find("(") + 1 : stat.rfind(")")]
        fields = stat[stat.rfind(")") + 2 :].split()
        table[int(entry)] = (int(fields[1]), comm, fields[0])
    return table


def clip_processes(root: int | None = None) -> list[int]:
    """Live clip processes (:data:`CLIP_PROCESS_NAME`) among the descendants of ``root`` (this process)."""
    table = _proc_table()
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    found, todo = [], list(children.get(root or os.getpid(), []))
    while todo:
        pid = todo.pop()
        todo.extend(children.get(pid, []))
        _, comm, state = table[pid]
        if comm == CLIP_PROCESS_NAME and state not in ("Z", "X"):
            found.append(pid)
    return sorted(found)


def stop_clip_processes(timeout_s: float = 10.0) -> list[int]:
    """SIGTERM every clip process below this one and wait up to ``timeout_s`` for them to clean up and
    exit (their staging and temp files are removed by :func:`hdtf3d.shards.publish.publish_clip`);
    SIGKILL what is left. Returns the pids stopped. Call before killing the pool's workers: a worker's
    death takes its clip process with it (PR_SET_PDEATHSIG) before that could clean up."""
    pids = clip_processes()
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and set(pids) & set(clip_processes()):
        time.sleep(0.02)
    for pid in set(clip_processes()) & set(pids):
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    return pids


def signal_name(exitcode: int | None) -> str | None:
    """``SIGSEGV`` for a child killed by signal 11 (exit code -11); None when it exited by itself."""
    if exitcode is None or exitcode >= 0:
        return None
    try:
        return signal.Signals(-exitcode).name
    except ValueError:
        return f"signal {-exitcode}"


def crash_outcome(exitcode: int | None, stage: str | None) -> dict[str, Any]:
    """The outcome of a child that died (or exited without sending its outcome)."""
    sig = signal_name(exitcode)
    where = f" in stage '{stage}'" if stage else ""
    if sig is not None:
        message = f"the clip's worker process was killed by {sig}{where}"
    else:
        message = f"the clip's worker process exited with status {exitcode} without a result{where}"
    return {
        "ok": False,
        "crash": {"error": sig or "WorkerExited", "signal": sig, "stage": stage, "message": message},
    }


def run_isolated(
    fn: TaskFn, payload: bytes, shared: bytes, intra_op: int, preload: list[str]
) -> dict[str, Any]:
    """Run ``fn(payload, shared)`` in a fresh child of this process's forkserver; see the module docstring.

    ``preload``: modules the forkserver imports once when it starts (the track module).
    """
    ctx = multiprocessing.get_context("forkserver")
    # joblib's loky registers the "loky" start method, which each child's spawn data names in a loky worker
    ctx.set_forkserver_preload(["joblib.externals.loky", *preload])  # used when the forkserver starts
    stage = ctx.RawArray(ctypes.c_char, _STAGE_BYTES)
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(fn, payload, shared, intra_op, send, stage), daemon=True)
    proc.start()
    send.close()
    outcome: dict[str, Any] | None = None
    try:
        outcome = recv.recv()
    except EOFError:  # the child died (or exited) before sending its outcome
        pass
    finally:
        recv.close()
    proc.join()
    if outcome is not None:  # complete, even if the child then died on its way out
        return outcome
    return crash_outcome(proc.exitcode, stage.value.decode(errors="replace") or None)

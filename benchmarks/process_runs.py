"""Whole-process timings: a fresh ``hdtf3d`` (or ``python -c``) child, its wall time and its own CPU time.

CPU time is the child's user + sys from ``os.wait4`` (not ``RUSAGE_CHILDREN``, which other children of
the harness, such as a dataset family's worker pool, could change meanwhile). Every child gets the
same environment (:func:`child_env`): Python's bytecode cache on, in a folder of the harness run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.common import REPO

#: the LiteRT module hdtf3d's perception imports (hdtf3d/perception/runtime.py, TfliteModel)
LITERT_MODULE = "ai_edge_litert.interpreter"
#: the runtimes a landmarks-only ``track`` cannot do without: the import floor of a whole process
FLOOR_IMPORTS = ("numpy", "av", "cv2", "pyarrow.parquet", LITERT_MODULE)


@dataclass(frozen=True)
class ProcessRun:
    """One finished child: wall seconds, CPU seconds (user + sys), exit status and its stdout."""

    wall_s: float
    cpu_s: float
    returncode: int
    stdout: str
    stderr_tail: str

    def result(self) -> dict[str, Any]:
        """The child's stdout as JSON (``hdtf3d track --json``); {} when it is not JSON."""
        try:
            out = json.loads(self.stdout)
        except ValueError:
            return {}
        return out if isinstance(out, dict) else {}

    def to_json(self) -> dict[str, Any]:
        return {"wall_s": self.wall_s, "cpu_s": self.cpu_s, "returncode": self.returncode}


def child_env(pycache: Path) -> dict[str, str]:
    """This process's environment with Python's bytecode cache on, written under ``pycache``.

    This VM sets ``PYTHONDONTWRITEBYTECODE=1``, so every process would compile hdtf3d's ~100 modules
    from source (~0.3 s CPU) where an installed package has its ``.pyc`` files; ``PYTHONPYCACHEPREFIX``
    keeps the cache out of the source tree (docs/benchmarks.md, "Fixed cost of a 1-frame track").
    """
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPYCACHEPREFIX"] = str(pycache)
    return env


def hdtf3d_command() -> list[str]:
    """The ``hdtf3d`` console script of this interpreter's environment (``python -m hdtf3d`` without one)."""
    script = Path(sys.executable).with_name("hdtf3d")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "hdtf3d"]


def run_process(argv: list[str], env: dict[str, str], timeout_s: float = 900.0) -> ProcessRun:
    """Run ``argv`` to completion (killed after ``timeout_s``); wall and CPU time of that child alone."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=out, stderr=err, env=env, cwd=REPO)
        killer = threading.Timer(timeout_s, proc.kill)
        killer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            killer.cancel()
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here: Popen must not wait again
        out.seek(0)
        err.seek(0)
        stdout = out.read().decode(errors="replace")
        stderr = err.read().decode(errors="replace")
    return ProcessRun(wall, usage.ru_utime + usage.ru_stime, proc.returncode, stdout, stderr[-2000:])


def checked(run: ProcessRun, what: str) -> ProcessRun:
    """``run``, or RuntimeError naming ``what`` when the child failed."""
    if run.returncode != 0:
        raise RuntimeError(f"{what}: exit {run.returncode}: {run.stderr_tail.strip()[-600:]}")
    return run


def track_process(video: Path, out_dir: Path, env: dict[str, str], *extra: str) -> ProcessRun:
    """``hdtf3d track VIDEO -o OUT_DIR --no-progress --json [extra]`` as a fresh process (checked)."""
    argv = [*hdtf3d_command(), "track", str(video), "-o", str(out_dir), "--no-progress", "--json", *extra]
    return checked(run_process(argv, env), f"hdtf3d track {video.name} {' '.join(extra)}".strip())


def import_process(env: dict[str, str], modules: tuple[str, ...] = FLOOR_IMPORTS) -> ProcessRun:
    """``python -c "import <modules>"`` as a fresh process (checked); no modules: ``python -c pass``."""
    code = f"import {', '.join(modules)}" if modules else "pass"
    return checked(run_process([sys.executable, "-c", code], env), f"python -c {code!r}")

"""Family ``landmarks_only``: ``hdtf3d track`` as it runs by default with the demo assets (``--encoders
auto`` -> landmarks only) on the demo clip (512x512, 8 s, 200 frames), each figure next to its floor.

- Stage loop: ``track_clip`` in this process after a warm-up (models loaded, lru-cached), the sum of its
  stage timer (decode, shots, perception, fit, smooth, audio, sync, write); fastest of
  ``e2e_repeats``. The perception models' calls are counted during the run.
- Floors: each LiteRT model alone (the very interpreters ``track`` loaded, warm, on a fixed input),
  decode alone (the same decode config), and the stage-loop floor = decode + the counted model calls
  at their own cost + the whole-clip fit (fit + smooth) + write, as measured in the run.
- Whole processes (:mod:`benchmarks.process_runs`): ``hdtf3d track`` of the clip, default and
  ``--encoders on`` alternating (fastest of each), a 1-frame clip after a warm-up run of each mode, and
  the import floor ``python -c "import numpy, av, cv2, pyarrow.parquet, ai_edge_litert.interpreter"``.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import DEMO_CLIP, FamilyResult, Row, auto_config, goal_row
from benchmarks.landmarks_floor import Floors, floor_table, measure_floors
from benchmarks.media_synth import encode_clip
from benchmarks.process_runs import ProcessRun, child_env, import_process, track_process
from benchmarks.workbench import Workbench, end_for_frames


@dataclass(frozen=True)
class Inputs:
    """The clip (the whole demo clip; its first ``settings.frames`` in smoke mode) and a 1-frame clip."""

    video: Path
    end_s: float | None  #: None: the whole clip
    one_frame: Path

    def end_args(self) -> list[str]:
        return [] if self.end_s is None else ["--end", f"{self.end_s:.6f}"]


@dataclass(frozen=True)
class StageLoop:
    """The fastest in-process landmarks-only track of the clip, and its perception model calls."""

    result: Any  #: pipelines.track.TrackResult
    calls: dict[str, int]  #: PerceptionModels field -> calls during that run
    stage_sums: list[float]  #: every run's stage-timer sum, seconds

    @property
    def frames(self) -> int:
        return int(self.result.num_frames)

    @property
    def seconds(self) -> float:
        return float(sum(self.result.stage_seconds.values()))


@contextmanager
def counted_calls(perception: Any) -> Iterator[dict[str, int]]:
    """Count ``run`` calls of each model of ``perception`` (a PerceptionModels) inside the block."""
    counts = {f.name: 0 for f in fields(perception)}
    models = {name: getattr(perception, name) for name in counts}
    for name, model in models.items():
        inner = model.run

        def run(tensor: np.ndarray, _inner: Any = inner, _name: str = name) -> Any:
            counts[_name] += 1
            return _inner(tensor)

        model.run = run  # the instance attribute shadows the method of track's own objects
    try:
        yield counts
    finally:
        for model in models.values():
            delattr(model, "run")


def _inputs(bench: Workbench) -> Inputs:
    one = encode_clip(DEMO_CLIP, bench.tmp / "landmarks_only_1frame.mp4", 0, 1)
    end = end_for_frames(DEMO_CLIP, bench.settings.frames) if bench.settings.smoke else None
    return Inputs(DEMO_CLIP, end, one)


def stage_loop(bench: Workbench, config: Any, assets: Any, inputs: Inputs) -> StageLoop:
    """Warm-up on the 1-frame clip, then ``e2e_repeats`` tracks of the clip; the fastest stage sum kept."""
    from pipelines.track import ClipSpec, loaded_models, track_clip

    track_clip(ClipSpec(video=inputs.one_frame, clip_id="lo_warm"), bench.tmp / "lo_warm", config, assets)
    perception = loaded_models(assets, config.encoders, config.encoder_session).perception  # track's own
    runs = []
    for k in range(max(1, bench.settings.e2e_repeats)):
        spec = ClipSpec(video=inputs.video, clip_id="lo_clip", end_s=inputs.end_s)
        with counted_calls(perception) as calls:
            result = track_clip(spec, bench.tmp / f"lo_inproc_{k}", config, assets)
        runs.append(StageLoop(result, dict(calls), []))
    best = min(runs, key=lambda r: r.seconds)
    return StageLoop(best.result, best.calls, [r.seconds for r in runs])


@dataclass(frozen=True)
class Processes:
    """Whole-process runs: fastest of each kind, plus every run's wall seconds."""

    landmarks: ProcessRun  #: default track of the clip (landmarks only)
    encoders_on: ProcessRun  #: ``--encoders on`` of the same clip
    one_frame: list[ProcessRun]  #: 1-frame tracks after the warm-ups
    imports: ProcessRun  #: the import floor
    python: ProcessRun  #: ``python -c pass``
    walls: dict[str, list[float]]

    @property
    def one_frame_best(self) -> ProcessRun:
        return min(self.one_frame, key=lambda r: r.wall_s)


def whole_processes(bench: Workbench, inputs: Inputs) -> Processes:
    """Warm-ups (1-frame, each mode: bytecode, dataclass code, optimised-model and parity caches), then the
    timed runs."""
    env = child_env(bench.tmp / "pycache")
    out = bench.tmp / "lo_proc"
    track_process(inputs.one_frame, out / "warm_default", env)
    track_process(inputs.one_frame, out / "warm_on", env, "--encoders", "on")
    n = 5 if not bench.settings.smoke else bench.settings.repeats
    ones = [track_process(inputs.one_frame, out / f"one_{k}", env) for k in range(n)]
    default, on = [], []
    for k in range(max(1, bench.settings.e2e_repeats)):
        end = inputs.end_args()
        default.append(track_process(inputs.video, out / f"clip_default_{k}", env, *end))
        on.append(track_process(inputs.video, out / f"clip_on_{k}", env, "--encoders", "on", *end))
    import_process(env)  # warm-up: the bytecode of the runtimes' own Python modules
    imports = [import_process(env) for _ in range(max(1, bench.settings.repeats))]
    python = [import_process(env, ()) for _ in range(max(1, bench.settings.repeats))]
    walls = {"1-frame": ones, "default": default, "encoders on": on, "imports": imports, "python": python}
    return Processes(
        landmarks=min(default, key=lambda r: r.wall_s),
        encoders_on=min(on, key=lambda r: r.wall_s),
        one_frame=ones,
        imports=min(imports, key=lambda r: r.cpu_s),
        python=min(python, key=lambda r: r.cpu_s),
        walls={k: [r.wall_s for r in v] for k, v in walls.items()},
    )


def _frames_of(run: ProcessRun) -> int:
    frames = run.result().get("num_frames")
    if not isinstance(frames, int) or frames <= 0:
        raise RuntimeError(f"hdtf3d track --json gave no frame count: {run.stdout[-300:]!r}")
    return frames


def _rows(loop: StageLoop, floors: Floors, procs: Processes) -> list[Row]:
    frames = loop.frames
    proc_frames = _frames_of(procs.landmarks)
    if _frames_of(procs.encoders_on) != proc_frames:
        raise RuntimeError("track and track --encoders on saw different frame counts")
    stage_floor_ms = floors.stage_floor_ms(loop)
    proc_fps = proc_frames / procs.landmarks.wall_s
    whole_floor_s = procs.imports.wall_s + proc_frames * stage_floor_ms / 1e3
    one = procs.one_frame_best
    return [
        goal_row(
            f"stage loop, landmarks only ({frames} frames, in process)",
            frames / loop.seconds,
            "frames/s",
            ">=",
            60,
        ),
        Row("  its floor: decode + model calls alone + fit + write", 1e3 / stage_floor_ms, "frames/s"),
        goal_row(f"hdtf3d track, whole process ({proc_frames} frames)", proc_fps, "frames/s", ">=", 45),
        Row("  its floor: import floor + frames x stage-loop floor", proc_frames / whole_floor_s, "frames/s"),
        goal_row(
            "whole process: track (landmarks only) / track --encoders on",
            procs.encoders_on.wall_s / procs.landmarks.wall_s,
            "x",
            ">=",
            2,
        ),
        goal_row("1-frame track, whole process, caches warm", one.wall_s, "s", "<=", 0.5),
        Row("  1-frame track, CPU time (user + sys)", one.cpu_s, "s"),
        Row("  import floor, CPU time (numpy, av, cv2, pyarrow.parquet, LiteRT)", procs.imports.cpu_s, "s"),
        Row("  import floor, wall time", procs.imports.wall_s, "s"),
        Row("  python -c pass, CPU time", procs.python.cpu_s, "s"),
        *floors.rows(),
    ]


def _floor_share(procs: Processes) -> str:
    """What of the fastest 1-frame run the import floor explains."""
    one, imports = procs.one_frame_best, procs.imports
    if imports.cpu_s > 0.5:
        return f"the import floor alone ({imports.cpu_s:.2f} s CPU) is above the 0.5 s goal"
    return (
        f"the import floor is {imports.cpu_s:.2f} s CPU / {imports.wall_s:.2f} s wall of it; the rest "
        f"({one.cpu_s - imports.cpu_s:.2f} s CPU) is hdtf3d's own modules, loading the models and the "
        "1-frame clip's stages"
    )


def _notes(loop: StageLoop, floors: Floors, procs: Processes, choice: Any, load: list[Any]) -> list[str]:
    one = procs.one_frame
    r = loop.result
    return [
        f"{choice.reason}; demo clip {DEMO_CLIP.name}; goals as the issue states them for 2 cores "
        f"({os.cpu_count()} here); load average {load[0]} at the family's start, {load[1]} at its end",
        f"stage loop: fastest of {len(loop.stage_sums)} in-process runs after a 1-frame warm-up (stage sums "
        f"{', '.join(f'{s:.2f}' for s in loop.stage_sums)} s); its wall, model-loading-free: "
        f"{r.num_frames / r.wall_s:.1f} frames/s (config hash, probe and publish included)",
        floors.calls_note(loop),
        "whole processes: `hdtf3d track --no-progress --json`, fresh children, after one 1-frame warm-up "
        "run of each mode (bytecode, dataclass code (hdtf3d/code_cache.py), onnxruntime optimised-model, "
        "OpenVINO compiled-model and parity caches warm); this VM sets "
        "PYTHONDONTWRITEBYTECODE=1, so the children run without it and with PYTHONPYCACHEPREFIX in the "
        "harness's temporary folder (an installed package has its .pyc files); walls (s): "
        + "; ".join(f"{k} {', '.join(f'{x:.2f}' for x in v)}" for k, v in procs.walls.items()),
        f"1-frame track: fastest of {len(one)} (median {statistics.median(x.wall_s for x in one):.2f} s "
        f"wall, {statistics.median(x.cpu_s for x in one):.2f} s CPU); {_floor_share(procs)}",
    ]


def run(bench: Workbench) -> FamilyResult:
    """Stage loop, whole process, encoders-on ratio and 1-frame time, each next to its floor."""
    res = FamilyResult("landmarks_only", "7. landmarks-only track against its floor (512x512 demo clip)")
    load0 = [round(x, 2) for x in os.getloadavg()]
    t0 = time.perf_counter()
    config, assets, choice = auto_config(bench.assets)
    inputs = _inputs(bench)
    loop = stage_loop(bench, config, assets, inputs)
    floors = measure_floors(bench, config, assets, inputs.video, inputs.end_s)
    procs = whole_processes(bench, inputs)
    load1 = [round(x, 2) for x in os.getloadavg()]
    res.rows = _rows(loop, floors, procs)
    res.table = floor_table(loop, floors)
    res.notes = _notes(loop, floors, procs, choice, [load0, load1])
    res.details = {
        "encoders": choice.reason,
        "stage_loop": {
            "frames": loop.frames,
            "stage_seconds": loop.result.stage_seconds,
            "stage_sums": loop.stage_sums,
            "model_calls": loop.calls,
            "wall_s": loop.result.wall_s,
        },
        "floors": floors.to_json(),
        "stage_floor_ms": floors.stage_floor_ms(loop),
        "processes": {
            "landmarks": procs.landmarks.to_json() | {"frames": _frames_of(procs.landmarks)},
            "encoders_on": procs.encoders_on.to_json(),
            "one_frame": [r.to_json() for r in procs.one_frame],
            "imports": procs.imports.to_json(),
            "python": procs.python.to_json(),
            "walls": procs.walls,
        },
        "load_avg": {"start": load0, "end": load1},
        "family_s": time.perf_counter() - t0,
    }
    return res

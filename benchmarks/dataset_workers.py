"""Family ``dataset``: throughput of the dataset orchestrator with 1 vs 2 workers on the same clips."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from benchmarks.common import DEMO_CLIP, FamilyResult, Row, goal_row, per_frame_ms
from benchmarks.media_synth import encode_clip
from benchmarks.workbench import Workbench


def make_clips(folder: Path, clips: int, frames: int) -> list[Path]:
    """``clips`` distinct cuts of ``frames`` frames of the demo clip (consecutive, not overlapping)."""
    folder.mkdir(parents=True, exist_ok=True)
    return [encode_clip(DEMO_CLIP, folder / f"bench_clip_{k}.mp4", k * frames, frames) for k in range(clips)]


def run_workers(clip_dir: Path, out_dir: Path, workers: int, assets: Any) -> tuple[dict[str, Any], float]:
    """One ``run_dataset`` over ``clip_dir`` into a fresh ``out_dir``; (summary JSON, wall seconds)."""
    from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset
    from pipelines.track import TrackConfig

    t0 = time.perf_counter()
    plan = plan_dataset([clip_dir])
    split = choose_split(plan, None, None, 0)
    summary = run_dataset(
        plan, split, out_dir, TrackConfig(), assets, RunOptions(workers=workers, progress=False)
    )
    wall = time.perf_counter() - t0
    clips = summary["clips"]
    if clips["ok"] != clips["total"]:
        raise RuntimeError(
            f"dataset run with {workers} workers: {clips['failed']} of {clips['total']} clips "
            f"failed: {summary['failures']}"
        )
    return summary, wall


def run(bench: Workbench) -> FamilyResult:
    """Frames/s over all workers for 1 and 2 workers, and their ratio."""
    s = bench.settings
    res = FamilyResult("dataset", "4. dataset 1 vs 2 workers")
    clip_dir = bench.tmp / "dataset_in"
    make_clips(clip_dir, s.dataset_clips, s.dataset_clip_frames)
    walls: dict[int, float] = {}
    frames: dict[int, int] = {}
    for workers in (1, 2):
        summary, walls[workers] = run_workers(
            clip_dir, bench.tmp / f"dataset_out_{workers}", workers, bench.assets
        )
        frames[workers] = int(summary["frames"])
        res.details[f"workers_{workers}"] = {
            "wall_s": walls[workers],
            "frames": frames[workers],
            "summary_fps": summary["fps"],
        }
    fps = {w: frames[w] / walls[w] for w in walls}
    res.rows.append(goal_row("throughput 2 workers / 1 worker", fps[2] / fps[1], "x", ">=", 1.6))
    for w in (1, 2):
        res.rows.append(
            Row(
                f"{w} worker{'s' if w > 1 else ''}, wall per frame",
                per_frame_ms(walls[w], frames[w]),
                "ms/frame",
            )
        )
    cores = os.cpu_count() or 1
    res.notes.append(
        f"{s.dataset_clips} clips x {s.dataset_clip_frames} frames cut from the demo clip; wall time of "
        "run_dataset including worker start-up and per-clip model loading"
    )
    res.notes.append(
        f"{cores} cores: 1 worker already gets {cores} intra-op threads and 2 workers get "
        f"{max(1, cores // 2)} each (hdtf3d.threads), so a second worker can only recover what one "
        "process leaves idle (Python glue, decode, per-clip loading); ~1.6x needs more cores than workers"
    )
    return res

"""Family ``dataset``: throughput of the dataset orchestrator with 1, 2 and 4 workers on the same clips.

The config is what ``hdtf3d dataset`` runs by default (``--encoders auto``: landmarks only with the demo
assets). The clips are cut from the demo clip looped, long enough that each worker's start-up and the
parent's bookkeeping do not dominate; the runs go one after another on the same input, and the three
output folders must be byte-identical (every shard, wav, the manifest and the card): a goal row (files
differing == 0), so a difference is a goal not met in the report.
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path
from typing import Any

from benchmarks.common import DEMO_CLIP, FamilyResult, Row, auto_config, goal_row, per_frame_ms
from benchmarks.media_synth import encode_clip, loop_clip
from benchmarks.workbench import Workbench
from hdtf3d.media.decode import probe_video

WORKERS = (1, 2, 4)


def make_clips(folder: Path, clips: int, frames: int) -> list[Path]:
    """``clips`` distinct cuts of ``frames`` frames (consecutive, not overlapping) of the demo clip,
    looped first (packets remuxed) when it is too short for all of them."""
    folder.mkdir(parents=True, exist_ok=True)
    info = probe_video(DEMO_CLIP)
    src = DEMO_CLIP
    if clips * frames > info.num_frames:
        src = loop_clip(DEMO_CLIP, folder.parent / "dataset_source.mp4", (clips * frames + 1) / info.fps)
    return [encode_clip(src, folder / f"bench_clip_{k}.mp4", k * frames, frames) for k in range(clips)]


def run_workers(
    clip_dir: Path, out_dir: Path, workers: int, config: Any, assets: Any
) -> tuple[dict[str, Any], float]:
    """One ``run_dataset`` over ``clip_dir`` into a fresh ``out_dir``; (summary JSON, wall seconds)."""
    from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset

    t0 = time.perf_counter()
    plan = plan_dataset([clip_dir])
    split = choose_split(plan, None, None, 0)
    summary = run_dataset(plan, split, out_dir, config, assets, RunOptions(workers=workers, progress=False))
    wall = time.perf_counter() - t0
    clips = summary["clips"]
    if clips["ok"] != clips["total"]:
        raise RuntimeError(
            f"dataset run with {workers} workers: {clips['failed']} of {clips['total']} clips "
            f"failed: {summary['failures']}"
        )
    return summary, wall


def folder_digest(folder: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under ``folder``."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def differences(digests: dict[int, dict[str, str]]) -> list[str]:
    """Files that differ (or exist in only some folders) between the worker counts' outputs."""
    first = digests[WORKERS[0]]
    names = set().union(*(d.keys() for d in digests.values()))
    return sorted(n for n in names if any(d.get(n) != first.get(n) for d in digests.values()))


def identity_row(diff: list[str]) -> Row:
    """The goal that the worker counts' folders are byte-identical: no file differs."""
    return goal_row("files differing between the worker counts' folders", float(len(diff)), "files", "<=", 0)


def run(bench: Workbench) -> FamilyResult:
    """Frames/s over all workers for 1, 2 and 4 workers, their ratios, and the outputs compared."""
    s = bench.settings
    res = FamilyResult("dataset", "4. dataset 1, 2 and 4 workers (landmarks only)")
    config, assets, choice = auto_config(bench.assets)
    clip_dir = bench.tmp / "dataset_in"
    make_clips(clip_dir, s.dataset_clips, s.dataset_clip_frames)
    load0 = [round(x, 2) for x in os.getloadavg()]
    walls: dict[int, float] = {}
    frames: dict[int, int] = {}
    digests: dict[int, dict[str, str]] = {}
    for workers in WORKERS:
        out = bench.tmp / f"dataset_out_{workers}"
        summary, walls[workers] = run_workers(clip_dir, out, workers, config, assets)
        frames[workers] = int(summary["frames"])
        digests[workers] = folder_digest(out)
        res.details[f"workers_{workers}"] = {
            "wall_s": walls[workers],
            "frames": frames[workers],
            "summary_fps": summary["fps"],
            "summary_wall_s": summary["wall_s"],
        }
    load1 = [round(x, 2) for x in os.getloadavg()]
    fps = {w: frames[w] / walls[w] for w in walls}
    res.rows.append(goal_row("throughput 2 workers / 1 worker", fps[2] / fps[1], "x", ">=", 1.6))
    res.rows.append(Row("throughput 4 workers / 1 worker", fps[4] / fps[1], "x"))
    for w in WORKERS:
        label = f"{w} worker{'s' if w > 1 else ''}, wall per frame"
        res.rows.append(Row(label, per_frame_ms(walls[w], frames[w]), "ms/frame"))
    diff = differences(digests)
    res.rows.append(identity_row(diff))
    res.details["files_compared"] = len(digests[WORKERS[0]])
    res.details["files_differing"] = diff
    res.details["load_avg"] = {"start": load0, "end": load1}
    cores = os.cpu_count() or 1
    res.notes.append(
        f"{s.dataset_clips} clips x {s.dataset_clip_frames} frames (512x512, video only) cut from the demo "
        f"clip (looped when it is too short); default config (--encoders auto -> "
        f"{'on' if choice.run else 'off: landmarks only'}); wall time of run_dataset including worker "
        f"start-up; runs one after another, 1 then 2 then 4 workers; load average {load0} before, "
        f"{load1} after"
    )
    same = "byte-identical" if not diff else f"NOT identical ({', '.join(diff[:5])})"
    res.notes.append(f"the {len(WORKERS)} output folders ({len(digests[WORKERS[0]])} files each) are {same}")
    res.notes.append(
        f"{cores} cores: 1 worker gets {cores} intra-op threads, W workers max(1, {cores} // W) each "
        "(hdtf3d.threads); the whole-clip stage runs its BLAS at one thread by design (docs/determinism.md), "
        "so one worker leaves a core idle part of the time and a second fills it; more workers than "
        "cores only share them"
    )
    return res

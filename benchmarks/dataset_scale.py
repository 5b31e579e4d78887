"""Family ``dataset_scale``: the dataset orchestrator's own cost per clip at 10^3 / 10^4 / 10^5 clips, and
the start-up of a resumed run over 10^4 finished clips.

Bookkeeping: ``run_dataset`` with the in-process ``inline`` backend and a stub worker body that returns a
precomputed ok outcome (a realistic version-2 manifest entry, ~1 KB), so everything timed is the parent's
work: pickling the payloads, one journal line per clip, the summary, and folding the journal into
``_manifest.json`` at the start and the end. Each N runs in a fresh process (peak RSS = its own VmHWM),
after a 20-clip warm-up run (imports and first-call costs are not per-clip bookkeeping).

Resume: 10^4 clips written by ``tests/pipelines/fake_tracker.py`` (real shards and wavs of 2 frames;
written with ``fsync`` disabled to keep the setup short), then the same ``run_dataset`` again, timed: it
checks every clip (sizes + footer) and skips it.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import sys
import time
from pathlib import Path
from queue import Empty
from typing import TYPE_CHECKING, Any

from benchmarks.common import FamilyResult, Row, goal_row

if TYPE_CHECKING:
    from benchmarks.workbench import Workbench

REPO = Path(__file__).resolve().parents[1]
FAKE_DIR = REPO / "tests" / "pipelines"
SIZES = (1_000, 10_000, 100_000)
SMOKE_SIZES = (50, 100, 200)
RESUME_CLIPS = 10_000
SMOKE_RESUME_CLIPS = 50


def _vm_hwm_kb() -> int:
    """Peak resident set of this process (kB), from /proc/self/status (ru_maxrss where absent)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def _vm_rss_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def _entry(clip_id: str) -> dict[str, Any]:
    """A manifest entry like a real tracked clip's (5 assets, source checksum, track stats)."""
    from hdtf3d.shards.manifest import clip_entry

    meta = {
        "clip_id": clip_id, "fps": 25.0, "width": 512, "height": 512, "demo_assets": False,
        "assets": {a: {"sha256": "ab" * 32} for a in ("detector", "mesh", "iris", "coarse", "expression")},
        "config_hash": "0123456789abcdef",
        "source": {"path": f"/data/hdtf/videos/{clip_id}.mp4", "sha256": "cd" * 32},
        "stats": {"residual_median_px": 1.25, "residual_p95_px": 3.5, "face_found_ratio": 1.0},
    }  # fmt: skip
    entry = clip_entry(meta, rows=4000, last_timestamp_s=159.96, parquet=f"frames/{clip_id}.parquet",
                       parquet_sha256="ef" * 32, wav=f"audio/{clip_id}.wav", wav_sha256="01" * 32,
                       split=None)  # fmt: skip
    return {**entry, "parquet_bytes": 9_000_000, "wav_bytes": 5_120_044}


def stub_task(payload: bytes, shared: bytes) -> dict[str, Any]:
    """Worker body of the bookkeeping run: unpickle, return a precomputed ok outcome (no tracking)."""
    job = pickle.loads(payload)[0]
    return {"ok": True, "clip": job.clip_id, "entry": _entry(job.clip_id), "frames": 4000,
            "duration_s": 160.0, "truncated": None}  # fmt: skip


def _plan(n: int, video: Path) -> Any:
    from pipelines.dataset import ClipSpec, DatasetPlan

    return DatasetPlan([ClipSpec(f"clip{i:06d}", video, speaker=f"spk{i % 300:03d}") for i in range(n)])


def _split(plan: Any) -> Any:
    from pipelines.split import split_by_speaker

    return split_by_speaker({j.clip_id: j.speaker for j in plan.jobs}, max(1, len(plan.jobs) // 10), 0)


def _bookkeeping_child(n: int, tmp: str, queue: Any) -> None:
    from pipelines.dataset import RunOptions, run_dataset

    sys.path.insert(0, str(FAKE_DIR))
    video = Path(tmp) / "video.mp4"
    video.write_bytes(b"stub")
    opts = RunOptions(backend="inline", progress=False, track_module="fake_tracker")
    warm = _plan(20, video)  # imports and first-call costs, not per-clip bookkeeping
    run_dataset(warm, _split(warm), Path(tmp) / "warm", {"tag": 1}, None, opts, task=stub_task)
    base = _vm_rss_kb()
    t0 = time.perf_counter()
    plan = _plan(n, video)
    summary = run_dataset(plan, _split(plan), Path(tmp) / "out", {"tag": 1}, None, opts, task=stub_task)
    wall = time.perf_counter() - t0
    assert summary["clips"]["ok"] == n, summary["clips"]
    queue.put({"n": n, "wall_s": wall, "base_rss_kb": base, "peak_rss_kb": _vm_hwm_kb(),
               "manifest_bytes": (Path(tmp) / "out" / "_manifest.json").stat().st_size})  # fmt: skip


def _resume_child(n: int, tmp: str, queue: Any) -> None:
    from pipelines.dataset import RunOptions, run_dataset

    sys.path.insert(0, str(FAKE_DIR))
    folder = Path(tmp) / "videos"
    folder.mkdir()
    video = folder / "clip.mp4"
    video.write_text("ok 2")
    plan, out = _plan(n, video), Path(tmp) / "out"
    opts = RunOptions(backend="inline", progress=False, track_module="fake_tracker")
    real_fsync, t0 = os.fsync, time.perf_counter()
    os.fsync = lambda fd: None  # setup only: 10^4 small shards without waiting for the disk
    try:
        first = run_dataset(plan, _split(plan), out, {"tag": 1}, None, opts)
    finally:
        os.fsync = real_fsync
    setup = time.perf_counter() - t0
    assert first["clips"]["ok"] == n, first["clips"]
    t0 = time.perf_counter()
    again = run_dataset(plan, _split(plan), out, {"tag": 1}, None, opts)
    wall = time.perf_counter() - t0
    assert again["clips"]["skipped"] == n, again["clips"]
    queue.put({"n": n, "setup_s": setup, "resume_s": wall})


def _in_child(target: Any, n: int, tmp: Path) -> dict[str, Any]:
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    folder = tmp / f"{target.__name__}_{n}"
    folder.mkdir(parents=True)
    proc = ctx.Process(target=target, args=(n, str(folder), queue))
    proc.start()
    result = None
    while result is None and (proc.is_alive() or not queue.empty()):
        try:
            result = queue.get(timeout=1.0)
        except Empty:
            continue
    proc.join()
    if result is None or proc.exitcode != 0:
        raise RuntimeError(f"{target.__name__}({n}) exited with {proc.exitcode} without a result")
    return dict(result)


def run(bench: Workbench) -> FamilyResult:
    """Per-clip bookkeeping (ms, kB of peak RSS) at three sizes, their spread, and resume start-up."""
    smoke = bench.settings.smoke
    sizes = SMOKE_SIZES if smoke else SIZES
    res = FamilyResult("dataset_scale", "dataset bookkeeping at scale (fake clips)")
    per_ms: dict[int, float] = {}
    per_kb: dict[int, float] = {}
    for n in sizes:
        d = _in_child(_bookkeeping_child, n, bench.tmp / "dataset_scale")
        per_ms[n] = d["wall_s"] * 1e3 / n
        per_kb[n] = (d["peak_rss_kb"] - d["base_rss_kb"]) / n
        res.details[f"n_{n}"] = d
        res.rows.append(Row(f"bookkeeping per clip, {n} clips", per_ms[n], "ms/clip"))
        res.rows.append(Row(f"peak memory per clip, {n} clips", per_kb[n], "kB/clip"))
    res.rows.append(goal_row("per-clip time, largest / smallest over N", max(per_ms.values())
                             / min(per_ms.values()), "x", "<=", 1.5))  # fmt: skip
    res.rows.append(goal_row("per-clip peak memory, largest / smallest over N", max(per_kb.values())
                             / min(per_kb.values()), "x", "<=", 1.5))  # fmt: skip
    n_resume = SMOKE_RESUME_CLIPS if smoke else RESUME_CLIPS
    r = _in_child(_resume_child, n_resume, bench.tmp / "dataset_scale")
    res.details["resume"] = r
    res.rows.append(goal_row(f"resume start-up, {n_resume} finished clips", r["resume_s"], "s", "<=", 30.0))
    res.notes.append(
        "bookkeeping = wall time of run_dataset (inline backend, stub worker returning a ~1 KB v2 manifest "
        "entry) / clips: planning pickles, one journal line per clip, summary, journal folded into "
        "_manifest.json at start and end; peak memory = the run process's VmHWM minus its RSS before "
        "planning, per clip (the manifest is one JSON document, so the parent holds O(N) entries once)"
    )
    res.notes.append(
        f"resume: {n_resume} fake-tracker clips (2 frames, real shards + wavs; setup {r['setup_s']:.0f} s "
        "with fsync disabled), then the same run timed: per clip a stat of shard and wav and a Parquet "
        "footer read (warm page cache), all skipped"
    )
    return res

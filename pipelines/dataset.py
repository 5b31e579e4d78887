"""Many clips -> one shard directory: plan, skip what is done, run the rest in parallel, keep a ledger.

Flow of ``hdtf3d dataset``::

    INPUT... ─► expand_inputs ─► (HDTF annotations?) ─► ClipJob list ─► split ─► run_dataset
                                                                                   │
    parent: skip valid + same-config shards, fix the manifest, submit the rest ────┘
    worker (loky process or Ray task): apply thread budget ─► import runtimes ─► track_clip ─► shard + wav
    parent: per finished clip update _manifest.json and _failures.jsonl (atomic rewrites)

Only the parent writes ``_manifest.json``/``_failures.jsonl``; workers write ``<clip>.parquet`` and
``<clip>.wav`` atomically, so a run killed at any moment (even ``kill -9``) leaves only complete files plus
temp leftovers (removed by the next run). The rerun skips every finished clip and ends with the same
directory as an uninterrupted run. Each task catches its own exceptions and returns them as data; a worker
process that dies (segfault, OOM kill) is detected and its clips are retried one at a time in a fresh
process, so one bad video never stops the batch. One run per directory at a time (``.dataset.lock``).
"""

from __future__ import annotations

import fcntl
import importlib
import json
import os
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdtf3d.errors import AssetError, HDTF3DError, MediaError, NoFaceError, ShardError
from hdtf3d.shards.manifest import speaker_of
from hdtf3d.threads import budget_for_workers
from pipelines.dataset_exec import Task, run_tasks
from pipelines.hdtf import match_videos, parse_annotations
from pipelines.inputs import expand_inputs
from pipelines.split import SplitResult, no_split, split_by_speaker, split_from_file

FAILURES_NAME = "_failures.jsonl"
LOCK_NAME = ".dataset.lock"
BACKENDS = ("loky", "ray")
DEFAULT_TRACK_MODULE = "pipelines.track"
_STAGES: tuple[tuple[type[BaseException], str], ...] = (
    (MediaError, "decode"),
    (NoFaceError, "perception"),
    (AssetError, "assets"),
    (ShardError, "write"),
)


@dataclass(frozen=True)
class ClipJob:
    """One clip of the run (what a worker needs to build its ``ClipSpec``)."""

    clip_id: str
    video: Path
    start_s: float | None = None
    end_s: float | None = None
    speaker: str = ""  #: split grouping key
    extra: dict[str, Any] = field(default_factory=dict)  #: stored in the shard's source metadata


@dataclass
class DatasetPlan:
    """Clips to run plus what the planning found on the way (all listed in the summary)."""

    jobs: list[ClipJob]  #: sorted by clip id
    missing_videos: list[str] = field(default_factory=list)  #: annotated, absent on disk
    unannotated: list[str] = field(default_factory=list)  #: input files no annotation refers to
    annotation_problems: list[str] = field(default_factory=list)  #: ``file:line: reason``


@dataclass(frozen=True)
class RunOptions:
    """How to execute a dataset run."""

    workers: int = 1  #: parallel clips (loky processes, or Ray tasks in flight)
    backend: str = "loky"  #: "loky" (local joblib pool) or "ray"
    ray_address: str | None = None  #: Ray cluster address (None: start/attach a local instance)
    progress: bool = True  #: tqdm bar on stderr
    track_module: str = DEFAULT_TRACK_MODULE  #: module with ClipSpec, track_clip, config_hash (tests: a fake)


def plan_dataset(inputs: Sequence[str | Path], hdtf_annotations: Path | None = None) -> DatasetPlan:
    """Turn INPUT arguments (and optional HDTF annotations) into sorted clip jobs.

    Without annotations every file is one whole clip named by its stem. Raises HDTF3DError (exit 2) on
    bad inputs, on two files with the same stem, or when annotations match no file at all.
    """
    files = expand_inputs(inputs)
    if hdtf_annotations is None:
        by_id: dict[str, Path] = {}
        for path in files:
            if path.stem in by_id:
                raise HDTF3DError(path, f"clip id '{path.stem}' also used by {by_id[path.stem]}; rename one")
            by_id[path.stem] = path
        jobs = [ClipJob(cid, p, speaker=speaker_of(cid)) for cid, p in sorted(by_id.items())]
        return DatasetPlan(jobs=jobs)
    ann = parse_annotations(hdtf_annotations)
    match = match_videos(ann, files)
    if not match.clips:
        given = f"{len(files)} files given"
        raise HDTF3DError(hdtf_annotations, f"no input file matches the annotations ({given})")
    jobs = [
        ClipJob(c.clip_id, c.video, c.start_s, c.end_s, c.speaker, {"hdtf": c.metadata}) for c in match.clips
    ]
    return DatasetPlan(
        jobs=jobs,
        missing_videos=match.missing,
        unannotated=[str(p) for p in match.unannotated],
        annotation_problems=ann.problems + match.problems,
    )


def choose_split(
    plan: DatasetPlan,
    split_test: int | None,
    split_file: Path | None,
    seed: int,
    out_dir: Path | None = None,
) -> SplitResult:
    """The split of the run: from ``split_file``, seeded by speaker (``split_test``), else the split
    already recorded in ``out_dir``'s manifest (clips it does not list go to train; a rerun never
    silently moves test clips into training), else all train."""
    if split_test is not None and split_file is not None:
        raise HDTF3DError(None, "--split-test and --split-file are mutually exclusive")
    ids = [j.clip_id for j in plan.jobs]
    if split_file is not None:
        return split_from_file(split_file, ids)
    if split_test is not None:
        return split_by_speaker({j.clip_id: j.speaker for j in plan.jobs}, split_test, seed)
    if out_dir is not None:
        from hdtf3d.shards.manifest import load_manifest

        doc = load_manifest(out_dir, missing_ok=True)
        known = {c: e.get("split") for c, e in doc["clips"].items() if e.get("split")}
        if known and "split" in doc:
            assignment = {c: known.get(c, "train") for c in sorted(ids)}
            new = sorted(c for c in ids if c not in known)
            info = {**doc["split"], "test_clips": sum(v == "test" for v in assignment.values()),
                    "train_clips": sum(v == "train" for v in assignment.values()),
                    **({"added_to_train": new} if new else {})}  # fmt: skip
            return SplitResult(assignment, info)
    return no_split(ids)


def stage_of(err: BaseException) -> str:
    """Pipeline stage a failure belongs to (an explicit ``err.stage`` wins over the error type)."""
    explicit = getattr(err, "stage", None)
    if isinstance(explicit, str):
        return explicit
    return next((stage for kind, stage in _STAGES if isinstance(err, kind)), "track")


def _one_line(text: str, limit: int = 500) -> str:
    line = " ".join(text.split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def failure_row(job: ClipJob, stage: str, error: str, message: str) -> dict[str, Any]:
    """One ``_failures.jsonl`` row."""
    return {
        "clip": job.clip_id,
        "video": str(job.video),
        "start_s": job.start_s,
        "end_s": job.end_s,
        "stage": stage,
        "error": error,
        "message": _one_line(message),
    }


def track_task(payload: bytes) -> dict[str, Any]:
    """Worker body: unpickle (importing runtimes only now, after the thread budget), track, report as data."""
    job, config, assets, out_dir, track_module = pickle.loads(payload)
    try:
        mod = importlib.import_module(track_module)
        spec = mod.ClipSpec(video=job.video, clip_id=job.clip_id, start_s=job.start_s, end_s=job.end_s,
                            extra=job.extra)
        res = mod.track_clip(spec, out_dir, config, assets)
    except Exception as err:  # one bad clip must never stop the batch: report it as data
        return {"ok": False, "row": failure_row(job, stage_of(err), type(err).__name__, str(err))}
    return {
        "ok": True,
        "clip": job.clip_id,
        "shard": str(res.shard_path),
        "wav": str(res.wav_path) if res.wav_path else None,
        "frames": int(res.num_frames),
        "duration_s": float(res.duration_s),
        "truncated": res.truncated,
    }


def load_failures(out_dir: Path) -> dict[str, dict[str, Any]]:
    """Rows of ``_failures.jsonl`` by clip (missing file: empty; unparsable lines are dropped)."""
    path = out_dir / FAILURES_NAME
    rows: dict[str, dict[str, Any]] = {}
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict) and isinstance(row.get("clip"), str):
                rows[row["clip"]] = row
    return rows


def write_failures(out_dir: Path, rows: dict[str, dict[str, Any]]) -> None:
    """Rewrite ``_failures.jsonl`` atomically (sorted by clip; removed when empty)."""
    from hdtf3d.shards.writer import atomic_write_bytes

    path = out_dir / FAILURES_NAME
    if not rows:
        path.unlink(missing_ok=True)
        return
    text = "".join(json.dumps(rows[c], sort_keys=True) + "\n" for c in sorted(rows))
    atomic_write_bytes(path, text.encode())


def set_manifest_split(out_dir: Path, info: dict[str, Any]) -> None:
    """Store the split description as the manifest's top-level ``split`` (parent process only)."""
    from hdtf3d.shards.manifest import load_manifest, update_manifest

    if load_manifest(out_dir, missing_ok=True).get("split") != info:
        update_manifest(out_dir, {}, top_level={"split": info})


def _same_source(source: dict[str, Any], job: ClipJob) -> bool:
    """The shard was made from this job's video (file name, size when recorded) and interval."""
    if Path(str(source.get("path", ""))).name != job.video.name:
        return False
    if source.get("start_s") != job.start_s or source.get("end_s") != job.end_s:
        return False
    size = source.get("size_bytes")
    return size is None or (job.video.is_file() and job.video.stat().st_size == size)


def shard_is_current(shard: Path, chash: str, job: ClipJob | None = None) -> bool:
    """A finished shard that validates, was made with config hash ``chash`` (and has its wav) and,
    given ``job``, from the job's source video and interval."""
    from hdtf3d.shards.layout import wav_for_shard
    from hdtf3d.shards.reader import read_shard
    from hdtf3d.shards.validate import validate_shard

    if not shard.is_file():
        return False
    try:
        if validate_shard(shard):
            return False
        meta = read_shard(shard).metadata
    except HDTF3DError:
        return False
    if meta.get("config_hash") != chash:
        return False
    if job is not None and not _same_source(meta.get("source") or {}, job):
        return False
    audio = meta.get("audio") or {}
    return not audio.get("present") or wav_for_shard(shard).is_file()


def remove_temp_leftovers(out_dir: Path) -> list[str]:
    """Delete temp files of interrupted atomic writes (names from ``hdtf3d.shards.writer``) and clips
    left half-staged in ``.incoming-<clip>/`` by a killed run (only the run holding the lock writes there)."""
    from hdtf3d.shards.layout import ShardLayout, is_temp_name
    from hdtf3d.shards.publish import STAGING_PREFIX

    removed = []
    layout = ShardLayout.of(out_dir)
    for folder in sorted({out_dir, layout.frames_dir, layout.audio_dir}):
        for path in sorted(folder.iterdir()) if folder.is_dir() else []:
            if path.is_file() and is_temp_name(path.name):
                path.unlink(missing_ok=True)
                removed.append(layout.relative(path))
    for staging in sorted(out_dir.glob(f"{STAGING_PREFIX}*")):
        if staging.is_dir():
            for path in sorted(staging.iterdir()):
                path.unlink(missing_ok=True)
                removed.append(f"{staging.name}/{path.name}")
            staging.rmdir()
    return removed


class _DirLock:
    """Exclusive non-blocking lock on ``<out>/.dataset.lock``: one dataset run per directory."""

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / LOCK_NAME
        self.fd = -1

    def __enter__(self) -> _DirLock:
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            os.close(self.fd)
            raise HDTF3DError(self.path.parent, "another hdtf3d dataset run is writing here") from exc
        return self

    def __exit__(self, *exc: object) -> None:
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


ProgressHook = Callable[[str, dict[str, Any]], None]


def run_dataset(
    plan: DatasetPlan,
    split: SplitResult,
    out_dir: Path,
    config: Any,
    assets: Any,
    options: RunOptions,
    on_clip: ProgressHook | None = None,
) -> dict[str, Any]:
    """Track every planned clip not already done into ``out_dir``; returns the JSON summary.

    ``config`` is a ``pipelines.track.TrackConfig`` and ``assets`` an ``AssetSet``; ``on_clip`` is called
    in the parent with each finished clip's outcome (the CLI drives its progress bar from it).
    """
    from hdtf3d.shards.card import write_card
    from hdtf3d.shards.layout import ShardLayout
    from hdtf3d.shards.manifest import load_manifest, manifest_entry, update_manifest
    from pipelines.dataset_summary import Summary

    if options.workers < 1:
        raise HDTF3DError(None, f"--workers must be >= 1, got {options.workers}")
    out_dir.mkdir(parents=True, exist_ok=True)
    layout = ShardLayout.for_writing(out_dir)
    chash = importlib.import_module(options.track_module).config_hash(config, assets)
    summary = Summary(total=len(plan.jobs), plan=plan, split=split.info, config_hash=chash,
                      workers=options.workers, backend=options.backend)
    with _DirLock(out_dir):
        remove_temp_leftovers(out_dir)
        set_manifest_split(out_dir, split.info)
        failures = load_failures(out_dir)
        manifest = load_manifest(out_dir, missing_ok=True)["clips"]
        todo: list[ClipJob] = []
        for job in plan.jobs:
            shard = layout.shard(job.clip_id)
            if shard_is_current(shard, chash, job):
                wav = layout.wav(job.clip_id)
                entry = manifest_entry(
                    shard, wav if wav.is_file() else None, split.assignment[job.clip_id], job.speaker
                )
                if manifest.get(job.clip_id) != entry:
                    update_manifest(out_dir, {job.clip_id: entry})
                failures.pop(job.clip_id, None)
                summary.add_skipped(entry)
            else:
                todo.append(job)
        write_failures(out_dir, failures)
        by_id = {j.clip_id: j for j in todo}
        payloads = [
            Task(j.clip_id, pickle.dumps((j, config, assets, out_dir, options.track_module))) for j in todo
        ]
        budget = budget_for_workers(options.workers)
        summary.start(len(todo), progress=options.progress)
        if options.backend not in BACKENDS:
            raise HDTF3DError(None, f"unknown backend '{options.backend}' (choose: {', '.join(BACKENDS)})")
        outcomes = run_tasks(
            payloads, track_task, options.backend, options.workers, budget, options.ray_address
        )
        for clip_id, outcome in outcomes:
            job = by_id[clip_id]
            if outcome["ok"]:
                new_wav = Path(outcome["wav"]) if outcome["wav"] else None
                shard_path = Path(outcome["shard"])
                entry = manifest_entry(shard_path, new_wav, split.assignment[clip_id], job.speaker)
                update_manifest(out_dir, {clip_id: entry})
                failures.pop(clip_id, None)
                summary.add_ok(outcome, entry)
            else:
                crash = outcome.get("crash")
                row = outcome["row"] if crash is None else failure_row(
                    job, "worker", crash["error"], crash["message"]
                )
                _drop_stale(out_dir, clip_id)
                failures[clip_id] = row
                summary.add_failed(row)
            write_failures(out_dir, failures)
            if on_clip is not None:
                on_clip(clip_id, outcome)
        write_card(out_dir)
        summary.finish()
    return summary.to_json()


def _drop_stale(out_dir: Path, clip_id: str) -> None:
    """A clip that failed now must not keep an older shard (other config) in the directory."""
    from hdtf3d.shards.layout import ShardLayout
    from hdtf3d.shards.manifest import update_manifest

    layout = ShardLayout.of(out_dir)
    for path in (layout.shard(clip_id), layout.wav(clip_id)):
        path.unlink(missing_ok=True)
    update_manifest(out_dir, {clip_id: None})


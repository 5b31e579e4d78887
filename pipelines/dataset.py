"""Many clips -> one shard directory: plan, skip what is done, run the rest in parallel, keep a ledger.

Flow of ``hdtf3d dataset``::

    INPUT... ─► expand_inputs ─► (HDTF annotations?) ─► ClipSpec list ─► split ─► run_dataset
                                                                                   │
    parent: fold a killed run's journal into the manifest, skip clips whose entry  │
            still matches their files (sizes + footer), submit the rest ───────────┘
    worker (loky process or Ray task): thread budget ─► child process per clip ─► track_clip ─► publish
            ─► manifest entry (checksums, sizes) returned as data
    parent: per finished clip append one journal line; at the end fold the journal into _manifest.json
            and _failures.jsonl (pipelines.dataset_journal)

Only the parent writes the journal, manifest and ledger; workers publish ``frames/<clip>.parquet`` and
``audio/<clip>.wav`` atomically, so a run killed at any moment (even ``kill -9``) leaves only complete files
plus temp leftovers (removed by the next run). The rerun skips every finished clip and ends with the same
directory as an uninterrupted run. Each clip runs in its own child process and catches its own exceptions
(application errors: recorded, never retried); a child that dies (segfault, OOM kill) or a lost worker or
node is a system failure, retried up to ``max_retries`` times, then recorded with its signal and the stage
it was in, and the batch goes on. One run per directory at a time (``.dataset.lock``).
"""

from __future__ import annotations

import contextlib
import fcntl
import importlib
import os
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from hdtf3d import interrupts, stage_timer
from hdtf3d.errors import AssetError, HDTF3DError, MediaError, NoFaceError, ShardError
from hdtf3d.shards.manifest import speaker_of
from pipelines import dataset_shots as shots
from pipelines.dataset_plan import ClipSpec, DatasetPlan
from pipelines.hdtf import match_videos, parse_annotations
from pipelines.inputs import expand_inputs
from pipelines.split import (
    SplitResult,
    no_split,
    speakers_from_file,
    split_by_speaker,
    split_by_speaker_count,
    split_from_file,
)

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
class RunOptions:
    """How to execute a dataset run."""

    workers: int = 1  #: parallel clips (loky processes, or Ray tasks in flight)
    backend: str = "loky"  #: "loky" (local joblib pool) or "ray" (benchmarks: "inline")
    ray_address: str | None = None  #: Ray cluster address (None: start/attach a local instance)
    max_retries: int = 2  #: extra attempts of a clip after a system failure (its process/node died)
    gpus_per_worker: float = 0.0  #: Ray GPUs reserved per task (fractional: workers share a GPU)
    progress: bool = True  #: tqdm bar on stderr
    track_module: str = DEFAULT_TRACK_MODULE  #: module with ClipSpec, track_clip, config_hash (tests: a fake)

    def check(self) -> None:
        """Refuse impossible options (HDTF3DError, exit 2)."""
        for bad, why in ((self.workers < 1, f"--workers must be >= 1, got {self.workers}"),
                         (self.max_retries < 0, f"--max-retries must be >= 0, got {self.max_retries}"),
                         (self.backend not in (*BACKENDS, "inline"),
                          f"unknown backend '{self.backend}' (choose: {', '.join(BACKENDS)})")):
            if bad:
                raise HDTF3DError(None, why)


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
        jobs = [ClipSpec(cid, p, speaker=speaker_of(cid)) for cid, p in sorted(by_id.items())]
        shots.refuse_shot_id_clashes(jobs)
        return DatasetPlan(jobs=jobs)
    ann = parse_annotations(hdtf_annotations)
    match = match_videos(ann, files)
    if not match.clips:
        raise HDTF3DError(hdtf_annotations, f"no input file matches the annotations ({len(files)} given)")
    jobs = [ClipSpec(c.clip_id, c.video, c.start_s, c.end_s, c.speaker, {"hdtf": c.metadata})
            for c in match.clips]
    shots.refuse_shot_id_clashes(jobs)
    return DatasetPlan(
        jobs=jobs,
        missing_videos=match.missing,
        unannotated=[str(p) for p in match.unannotated],
        annotation_problems=ann.problems + match.problems,
    )


def with_speakers(plan: DatasetPlan, speakers_file: Path | None) -> DatasetPlan:
    """The plan with each job's speaker taken from ``speakers_file`` (CSV ``clip,speaker``, every clip
    listed); unchanged without a file (speakers then follow the clip-id rule, ``speaker_of``)."""
    if speakers_file is None:
        return plan
    table = speakers_from_file(speakers_file, [j.clip_id for j in plan.jobs])
    jobs = [replace(j, speaker=table[j.clip_id]) for j in plan.jobs]
    return replace(plan, jobs=jobs)


def choose_split(
    plan: DatasetPlan,
    split_test: int | None,
    split_file: Path | None,
    seed: int,
    out_dir: Path | None = None,
    split_test_speakers: int | None = None,
) -> SplitResult:
    """The split of the run: from ``split_file``, seeded by speaker (``split_test``), else the split
    already recorded in ``out_dir``'s manifest (clips it does not list go to train; a rerun never
    silently moves test clips into training), else all train."""
    if sum(x is not None for x in (split_test, split_file, split_test_speakers)) > 1:
        raise HDTF3DError(None, "--split-test, --split-test-speakers and --split-file are mutually exclusive")
    ids = [j.clip_id for j in plan.jobs]
    if split_test_speakers is not None:
        return split_by_speaker_count({j.clip_id: j.speaker for j in plan.jobs}, split_test_speakers, seed)
    if split_file is not None:
        return split_from_file(split_file, ids)
    if split_test is not None:
        return split_by_speaker({j.clip_id: j.speaker for j in plan.jobs}, split_test, seed)
    if out_dir is not None:
        from hdtf3d.shards.manifest import load_manifest

        doc = load_manifest(out_dir, missing_ok=True)
        known = {shots.source_of(c, e): e.get("split") for c, e in doc["clips"].items() if e.get("split")}
        if known and isinstance(doc.get("split"), dict):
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


def failure_row(
    job: ClipSpec, stage: str | None, error: str, message: str, signal: str | None = None, attempts: int = 1
) -> dict[str, Any]:
    """One ``_failures.jsonl`` row. ``signal``: the signal that killed the clip's process (crashes only);
    ``stage``: the pipeline stage it failed in (None: unknown, e.g. its node was lost)."""
    return {
        "clip": job.clip_id,
        "video": str(job.video),
        "start_s": job.start_s,
        "end_s": job.end_s,
        "stage": stage,
        "error": error,
        "message": _one_line(message),
        "signal": signal,
        "attempts": attempts,
    }


def track_task(payload: bytes, shared: bytes) -> dict[str, Any]:
    """Worker body: unpickle (importing runtimes only now, after the thread budget), track, report the
    published clip's manifest entry (checked before publishing, handed over by ``on_published``; plus
    the files' sizes) as data: the parent records it (journal, then one manifest write)."""
    from hdtf3d.shards.layout import STOP_MARKER_ENV, STOP_MARKER_NAME
    from pipelines.dataset_resume import with_sizes

    job, out_dir, track_module = pickle.loads(payload)
    config, assets, precision = pickle.loads(shared)  # the parent's one precision decision
    os.environ[STOP_MARKER_ENV] = str(Path(out_dir) / STOP_MARKER_NAME)  # publish nothing once it exists
    published: dict[str, dict[str, Any]] = {}
    try:
        stage_timer.enter("setup")
        mod = importlib.import_module(track_module)
        spec = mod.ClipSpec(video=job.video, clip_id=job.clip_id, start_s=job.start_s, end_s=job.end_s,
                            extra=job.extra)
        res = mod.track_clip(spec, out_dir, config, assets, on_published=published.__setitem__,
                             plan=precision)  # fmt: skip
        stage_timer.enter("record")
        parts = getattr(res, "shots", None) or [res]  # one clip per shot when the interval has cuts
        entries = {p.clip_id: with_sizes(published[p.clip_id], Path(p.shard_path),
                                         Path(p.wav_path) if p.wav_path else None)
                   for p in parts}  # fmt: skip
        entries = {c: {**e, "speaker": job.speaker or e["speaker"]} for c, e in entries.items()}
    except Exception as err:  # one bad clip must never stop the batch: report it as data
        return {"ok": False, "row": failure_row(job, stage_of(err), type(err).__name__, str(err)),
                "published": sorted(published)}  # shots published before the failure: removed by the parent
    return {
        "ok": True,
        "clip": job.clip_id,
        "entry": entries[parts[0].clip_id],
        "entries": entries,
        "frames": sum(int(p.num_frames) for p in parts),
        "duration_s": sum(float(p.duration_s) for p in parts),
        "truncated": res.truncated,
    }


def _write_stop_marker(out_dir: Path) -> None:
    """The stop marker every clip process of this run checks right before publishing (never through a
    link; the next run's clean-up removes it with the other temp names)."""
    from hdtf3d.shards.publish import stop_marker_hooks

    stop_marker_hooks(out_dir)[0]()


def _stop_run(outcomes: Any, layout: Any) -> None:
    """After a signal (or an error) in the parent: the stop marker first (clip processes it cannot signal,
    Ray's, publish nothing more), then workers and clip processes stopped, then their leftovers removed."""
    from pipelines.dataset_resume import remove_temp_leftovers

    signalled = interrupts.received() is not None
    if signalled:
        _write_stop_marker(layout.root)
    getattr(outcomes, "close", lambda: None)()
    if signalled:
        with contextlib.suppress(HDTF3DError, OSError):  # the signal stays the outcome
            remove_temp_leftovers(layout)


class _DirLock:
    """Exclusive non-blocking lock on ``<out>/.dataset.lock``: one dataset run per directory."""

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / LOCK_NAME
        self.fd = -1

    def __enter__(self) -> _DirLock:
        from hdtf3d.safe_paths import open_nofollow

        self.fd = open_nofollow(self.path, os.O_RDWR | os.O_CREAT)  # a link: refused, nothing created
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


def _crash_row(job: ClipSpec, outcome: dict[str, Any]) -> dict[str, Any]:
    crash = outcome["crash"]
    return failure_row(job, crash.get("stage"), crash["error"], crash["message"], crash.get("signal"),
                       int(outcome.get("attempts", 1)))  # fmt: skip


def _partition(
    plan: DatasetPlan, layout: Any, clips: dict[str, dict[str, Any]], chash: str, journal: Any
) -> tuple[list[ClipSpec], dict[str, dict[str, dict[str, Any]]]]:
    """(jobs to run, ``{job: {clip: entry}}`` of the jobs done). Done = every recorded entry of the job (one
    per shot: ``dataset_shots``) still matches (cheap check); a shard without such an entry is checked in
    full once and adopted into the journal when current."""
    from pipelines.dataset_resume import entry_is_current, published_entry, shard_is_current

    todo: list[ClipSpec] = []
    done: dict[str, dict[str, dict[str, Any]]] = {}
    by_source = shots.published_by_source(clips)
    for job in plan.jobs:
        ids = by_source.get(job.clip_id, [])
        if ids and ids != [job.clip_id]:  # published as shots
            if shots.shots_current(layout, job, ids, clips, chash):
                done[job.clip_id] = {c: clips[c] for c in ids}
            else:
                todo.append(job)
            continue
        entry = clips.get(job.clip_id)
        verdict = entry_is_current(layout, entry, job, chash) if entry is not None else None
        if verdict is None and shard_is_current(layout.shard(job.clip_id), chash, job):
            wav = layout.wav(job.clip_id)
            split = entry.get("split") if entry is not None else None
            entry = published_entry(layout.shard(job.clip_id), wav if wav.is_file() else None, split,
                                    job.speaker)  # fmt: skip
            journal.ok(job.clip_id, entry)
            verdict = True
        if verdict and entry is not None:
            if job.speaker and entry.get("speaker") != job.speaker:  # --speakers changed: record the new one
                entry = {**entry, "speaker": job.speaker}
                journal.ok(job.clip_id, entry)
            done[job.clip_id] = {job.clip_id: entry}
        else:
            todo.append(job)
    return todo, done


def run_dataset(
    plan: DatasetPlan,
    split: SplitResult,
    out_dir: Path,
    config: Any,
    assets: Any,
    options: RunOptions,
    on_clip: ProgressHook | None = None,
    task: Callable[[bytes, bytes], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Track every planned clip not already done into ``out_dir``; returns the JSON summary.

    ``config`` is a ``pipelines.track.TrackConfig`` and ``assets`` an ``AssetSet``; ``on_clip`` is called
    in the parent with each finished clip's outcome (the CLI drives its progress bar from it). ``task``
    replaces the worker body :func:`track_task` (the bookkeeping benchmark uses a stub).
    """
    from hdtf3d.shards.card import write_card
    from hdtf3d.shards.layout import ShardLayout
    from hdtf3d.shards.publish import stop_marker_hooks
    from pipelines.dataset_exec import ExecOptions, Task, run_tasks
    from pipelines.dataset_journal import Journal, consolidate
    from pipelines.dataset_resume import remove_temp_leftovers
    from pipelines.dataset_summary import Summary

    options.check()
    out_dir.mkdir(parents=True, exist_ok=True)
    layout = ShardLayout.for_writing(out_dir)
    track_mod = importlib.import_module(options.track_module)
    precision = track_mod.precision_plan(config, assets)  # decided once: the hash here and every clip
    chash = track_mod.config_hash(config, assets, precision)
    summary = Summary(total=len(plan.jobs), plan=plan, split=split.info, config_hash=chash,
                      workers=options.workers, backend=options.backend)
    with _DirLock(out_dir), interrupts.on_signal(*stop_marker_hooks(out_dir)):  # at once, on a signal
        remove_temp_leftovers(layout)
        state = consolidate(out_dir, split)  # replays the journal of a killed run
        with Journal(out_dir) as journal:
            todo, done = _partition(plan, layout, state["clips"], chash, journal)
            before = shots.published_by_source(state["clips"])  # what each job had published (stale ones go)
            for entries in done.values():
                summary.add_skipped(shots.merged_entry(entries))
            for clip_id in sorted(done.keys() & state["failures"].keys()):  # done now: leaves the ledger
                for cid, entry in sorted(done[clip_id].items()):
                    journal.ok(cid, entry)
            by_id = {j.clip_id: j for j in todo}
            tasks = [Task(j.clip_id, pickle.dumps((j, out_dir, options.track_module))) for j in todo]
            exec_opts = ExecOptions(backend=options.backend, workers=options.workers,
                                    max_retries=options.max_retries, ray_address=options.ray_address,
                                    gpus_per_worker=options.gpus_per_worker,
                                    preload=(options.track_module,))  # fmt: skip
            summary.start(len(todo), progress=options.progress)
            shared = pickle.dumps((config, assets, precision))  # once, not per clip (~5 KB with real ones)
            outcomes = run_tasks(tasks, task or track_task, exec_opts, shared)
            try:
                for clip_id, outcome in outcomes:
                    interrupts.check()  # after Ctrl-C / SIGTERM nothing more is recorded
                    job = by_id[clip_id]
                    if outcome["ok"]:
                        entries = {c: {**e, "split": split.assignment[clip_id]}
                                   for c, e in sorted(shots.outcome_entries(outcome).items())}  # fmt: skip
                        shots.record_published(layout, journal, before.get(clip_id, []), entries)
                        summary.add_ok(outcome, shots.merged_entry(entries))
                    else:
                        row = outcome["row"] if "crash" not in outcome else _crash_row(job, outcome)
                        row["attempts"] = int(outcome.get("attempts", 1))
                        # no older shard (other config) and no shot it published before failing stays
                        shots.drop_partial(layout, clip_id, [clip_id, *outcome.get("published", [])])
                        shots.drop_replaced(layout, journal, before.get(clip_id, []), {clip_id: {}})
                        journal.failed(clip_id, row)
                        summary.add_failed(row)
                    if on_clip is not None:
                        on_clip(clip_id, outcome)
            except BaseException:  # Interrupted (or an error): workers and clip processes stopped first,
                _stop_run(outcomes, layout)  # then what they were staging is removed
                raise
            interrupts.check()  # a signal whose exception was lost: the run is not finished
        summary.split = consolidate(out_dir, split)["split"]
        write_card(out_dir)
        summary.finish()
    return summary.to_json()

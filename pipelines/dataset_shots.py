"""One planned clip, several published clips: the bookkeeping of a dataset run for shot splits.

A job (one :class:`~pipelines.dataset_plan.ClipSpec`) whose interval has cuts is published as
``<clip>_s<k>`` clips (``pipelines.track_shots``); each has its own manifest entry, whose ``shot`` block
names the job (``of``) and every clip published with it (``clips``). The run records each entry, resumes
a job only when all of its clips are current, gives them the job's side of the split, and removes what a
job published before and does not publish now (e.g. ``<clip>`` before a cut was found, ``<clip>_s2``
after a config change merged two shots).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from hdtf3d.errors import HDTF3DError

if TYPE_CHECKING:
    from hdtf3d.shards.layout import ShardLayout
    from pipelines.dataset_plan import ClipSpec

SHOT_ID = re.compile(r"(.+)_s(\d+)")  #: a shot clip's id, <job>_s<k> (pipelines.track_shots.SHOT_SUFFIX)


def refuse_shot_id_clashes(jobs: Sequence[ClipSpec]) -> None:
    """A plan where one job's id is another job's shot clip id (``a`` and ``a_s1``) is refused (exit 2):
    their files and manifest entries would overwrite each other whenever ``a`` has a cut."""
    by_id = {j.clip_id: j for j in jobs}
    for job in jobs:
        m = SHOT_ID.fullmatch(job.clip_id)
        if m and m.group(1) in by_id:
            raise HDTF3DError(job.video, f"clip id '{job.clip_id}' is also the id of shot {m.group(2)} of "
                                         f"clip '{m.group(1)}' ({by_id[m.group(1)].video}); rename one")


def drop_partial(layout: ShardLayout, job_id: str, published: Sequence[str]) -> None:
    """The shot clips a job published before it failed (no manifest entry) leave the folder."""
    for clip_id in published:
        m = SHOT_ID.fullmatch(clip_id)
        if clip_id == job_id or (m is not None and m.group(1) == job_id):  # only this job's own clips
            layout.shard(clip_id).unlink(missing_ok=True)
            layout.wav(clip_id).unlink(missing_ok=True)


def source_of(clip_id: str, entry: dict[str, Any]) -> str:
    """The job a manifest entry was published for: its ``shot.of``, else its own id (shards made before
    schema 2.1, or by ``hdtf3d track`` of a clip without cut)."""
    shot = entry.get("shot")
    of = shot.get("of") if isinstance(shot, dict) else None
    return of if isinstance(of, str) and of else clip_id


def published_by_source(clips: dict[str, dict[str, Any]]) -> dict[str, list[str]]:
    """``{job clip id: [published clip ids, sorted]}`` of a manifest's entries."""
    out: dict[str, list[str]] = {}
    for clip_id in sorted(clips):
        out.setdefault(source_of(clip_id, clips[clip_id]), []).append(clip_id)
    return out


def complete(ids: list[str], clips: dict[str, dict[str, Any]]) -> bool:
    """Every clip the entries of ``ids`` say was published with them is there, and no other."""
    for clip_id in ids:
        shot = clips[clip_id].get("shot")
        listed = shot.get("clips") if isinstance(shot, dict) else [clip_id]
        if not isinstance(listed, list) or sorted(listed) != ids:
            return False
    return True


def outcome_entries(outcome: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """A worker's published entries by clip id (a worker reporting one ``entry``: that clip alone)."""
    entries = outcome.get("entries")
    if isinstance(entries, dict) and entries:
        return entries
    return {outcome["clip"]: outcome["entry"]}


def merged_entry(entries: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """What the run summary counts of a job's entries: rows and duration summed, the first flagged
    ``sync`` (else the first's)."""
    first = entries[min(entries)]
    syncs = [e["sync"] for _, e in sorted(entries.items()) if isinstance(e.get("sync"), dict)]
    flagged = [s for s in syncs if s.get("flagged")]
    return {
        **first,
        "rows": sum(int(e["rows"]) for e in entries.values()),
        "duration_s": sum(float(e["duration_s"]) for e in entries.values()),
        "sync": (flagged or syncs)[0] if syncs else None,
    }


def shots_current(layout: ShardLayout, job: ClipSpec, ids: list[str], clips: dict[str, dict[str, Any]],
                  chash: str) -> bool:
    """The job's shot clips ``ids`` are all there and each still current (the cheap check of
    :func:`pipelines.dataset_resume.entry_is_current`), with the job's speaker when one is given."""
    from pipelines.dataset_resume import entry_is_current

    if not complete(ids, clips):
        return False
    if job.speaker and any(clips[c].get("speaker") != job.speaker for c in ids):
        return False  # --speakers changed: tracked again (cheap to get right; rare)
    return all(entry_is_current(layout, clips[c], replace(job, clip_id=c), chash) is True for c in ids)


def record_published(layout: ShardLayout, journal: Any, before: list[str], now: dict[str, Any]) -> None:
    """Journal the entries ``now`` of one job (``{clip: entry}``; ``journal``: its ``Journal``), then
    drop what the job published ``before`` and not now."""
    for clip_id, entry in now.items():
        journal.ok(clip_id, entry)
    drop_replaced(layout, journal, before, now)


def drop_replaced(layout: ShardLayout, journal: Any, before: list[str], now: dict[str, Any]) -> None:
    """Clips a job published before and not now (another shot split) leave the folder and the manifest."""
    for clip_id in before:
        if clip_id not in now:
            layout.shard(clip_id).unlink(missing_ok=True)
            layout.wav(clip_id).unlink(missing_ok=True)
            journal.removed(clip_id)

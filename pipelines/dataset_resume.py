"""What a dataset run may skip: clips whose recorded entry still matches the files, checked cheaply.

Each finished clip's manifest entry records what its worker published: SHA-256 *and size* of the shard
(``parquet_bytes``) and of the wav (``wav_bytes``), and the config hash. At the next start a clip counts
as done when its files still have those sizes and the shard's footer (the Parquet footer only, a few KB,
not the data) names the same clip, config hash and source video/interval: a ``stat`` and a footer read
per clip, whatever the clip's length. ``hdtf3d validate`` stays the full check (every row, checksums).

A shard without such an entry (written by ``hdtf3d track``, by an older version, or published just before
a ``kill -9`` whose journal line was lost) is validated in full once and adopted if current.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from hdtf3d.errors import HDTF3DError
from hdtf3d.shards.layout import ShardLayout

if TYPE_CHECKING:
    from pipelines.dataset_plan import ClipSpec


def published_entry(shard: Path, wav: Path | None, split: str | None, speaker: str) -> dict[str, Any]:
    """Manifest entry of a shard found in the folder (read and hashed now) plus the file sizes the next
    start checks."""
    from hdtf3d.shards.manifest import manifest_entry

    return with_sizes(manifest_entry(shard, wav, split, speaker), shard, wav)


def with_sizes(entry: dict[str, Any], shard: Path, wav: Path | None) -> dict[str, Any]:
    """``entry`` plus the sizes of its published files (``parquet_bytes``, ``wav_bytes``)."""
    return {**entry, "parquet_bytes": shard.stat().st_size,
            "wav_bytes": wav.stat().st_size if wav is not None else None}  # fmt: skip


def same_source(source: dict[str, Any], job: ClipSpec) -> bool:
    """The shard was made from this job's video (file name, size when recorded) and interval."""
    if Path(str(source.get("path", ""))).name != job.video.name:
        return False
    if source.get("start_s") != job.start_s or source.get("end_s") != job.end_s:
        return False
    size = source.get("size_bytes")
    return size is None or (job.video.is_file() and job.video.stat().st_size == size)


def _footer(shard: Path) -> dict[str, Any] | None:
    from hdtf3d.shards.reader import file_metadata, open_parquet

    try:
        return file_metadata(open_parquet(shard), shard)
    except HDTF3DError:
        return None


def _footer_matches(meta: dict[str, Any] | None, chash: str, job: ClipSpec) -> bool:
    return (
        meta is not None
        and meta.get("clip_id") == job.clip_id
        and meta.get("config_hash") == chash
        and same_source(meta.get("source") or {}, job)
    )


def _unusable(clip_id: str, entry: dict[str, Any]) -> bool:
    """The entry could not make the dataset card (missing keys, wrong types): not kept as it is."""
    from hdtf3d.shards.card import unusable_entry

    return unusable_entry({"clips": {clip_id: entry}}) is not None


def _inside(root: Path, *paths: Path) -> bool:
    """Every path resolves inside the dataset folder (no symbolic link out of it)."""
    from hdtf3d.safe_paths import inside_problem

    return all(inside_problem(root, p) is None for p in paths)


def _size(path: Path) -> int | None:
    try:
        return path.stat().st_size
    except OSError:
        return None


def entry_is_current(layout: ShardLayout, entry: dict[str, Any], job: ClipSpec, chash: str) -> bool | None:
    """True: the recorded clip is intact and current (sizes + footer). False: stale or damaged.
    None: the entry records no sizes (not written by a dataset run): check the shard in full instead."""
    if not isinstance(entry.get("parquet_bytes"), int):
        return None
    rows, duration = entry.get("rows"), entry.get("duration_s")
    counted = isinstance(rows, int) and not isinstance(rows, bool) and rows > 0
    if not (counted and isinstance(duration, (int, float))) or _unusable(job.clip_id, entry):
        return False
    if entry.get("config_hash") != chash:
        return False  # a hand-edited or foreign entry: track the clip again rather than count it
    shard, wav = layout.shard(job.clip_id), layout.wav(job.clip_id)
    if not _inside(layout.root, shard, wav):
        return False  # a link out of the folder: never read; the clip is tracked again (replaces it)
    if _size(shard) != entry["parquet_bytes"]:
        return False
    if entry.get("wav_sha256") is not None and _size(wav) != entry.get("wav_bytes"):
        return False
    return _footer_matches(_footer(shard), chash, job)


def shard_is_current(shard: Path, chash: str, job: ClipSpec | None = None) -> bool:
    """Full check: a shard that validates, was made with config hash ``chash`` (and has its wav) and,
    given ``job``, from the job's source video and interval."""
    from hdtf3d.shards.layout import layout_of_shard, wav_for_shard
    from hdtf3d.shards.reader import read_shard
    from hdtf3d.shards.validate import validate_shard

    if not shard.is_file() or not _inside(layout_of_shard(shard).root, shard, wav_for_shard(shard)):
        return False
    try:
        if validate_shard(shard):
            return False
        meta = read_shard(shard).metadata
    except HDTF3DError:
        return False
    if meta.get("config_hash") != chash:
        return False
    if job is not None and not same_source(meta.get("source") or {}, job):
        return False
    audio = meta.get("audio") or {}
    return not audio.get("present") or wav_for_shard(shard).is_file()


def remove_temp_leftovers(layout: ShardLayout) -> list[str]:
    """Delete temp files of interrupted atomic writes and clips left half-staged in ``.incoming-<clip>/``
    by a killed run (only the run holding the directory lock writes there). Only what hdtf3d writes is
    deleted, and only inside real directories of the folder: a ``frames/`` or staging folder that is a
    symbolic link, or a staging folder holding foreign files, is left alone (publishing that clip then
    refuses it: :func:`hdtf3d.shards.publish.clear_staging`)."""
    from hdtf3d.safe_paths import real_dir_inside
    from hdtf3d.shards.layout import is_temp_name
    from hdtf3d.shards.publish import STAGING_PREFIX, clear_staging

    root = layout.root
    removed = []
    for folder in dict.fromkeys((root, layout.frames_dir, layout.audio_dir)):
        if folder != root and not real_dir_inside(root, folder):
            continue
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir()):
            if is_temp_name(path.name) and (path.is_symlink() or not path.is_dir()):
                path.unlink(missing_ok=True)  # a link itself, never its target
                removed.append(layout.relative(path))
    for staging in sorted(root.glob(f"{STAGING_PREFIX}*")):
        try:
            removed += [layout.relative(p) for p in clear_staging(root, staging)]
        except HDTF3DError:
            continue  # not ours to empty; validate ignores hidden names, publishing the clip refuses it
    return removed

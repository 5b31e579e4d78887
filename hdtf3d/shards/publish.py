"""Publishing a clip into a shard directory: stage, validate as a directory, then move into place.

The clip is staged in its own hidden folder ``<out>/.incoming-<clip_id>/`` as a complete one-clip shard
directory (shard, wav, manifest). :func:`hdtf3d.shards.validate.validate_dir` — the checks of
``hdtf3d validate`` — must accept that folder before anything is moved into ``<out>``; so a published
clip always passes ``hdtf3d validate`` (audio vs frames, checksums, metadata, every frame).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from hdtf3d.errors import ShardError
from hdtf3d.shards.manifest import LOCK_NAME, MANIFEST_NAME, manifest_entry, update_manifest
from hdtf3d.shards.validate import validate_dir
from hdtf3d.shards.writer import atomic_write_bytes, fsync_path

STAGING_PREFIX = ".incoming-"  #: per-clip staging folder ``<out>/.incoming-<clip_id>/`` (hidden)


def staging_dir(out_dir: Path, clip_id: str) -> Path:
    """The clip's own staging folder (one per clip, so parallel workers never share one)."""
    return out_dir / f"{STAGING_PREFIX}{clip_id}"


def _fresh_staging(out_dir: Path, clip_id: str) -> Path:
    """Create the clip's staging folder, emptied of what a killed earlier run left there."""
    staging = staging_dir(out_dir, clip_id)
    if staging.is_dir():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    return staging


def publish_clip(out_dir: Path, clip_id: str, wav: bytes | None, write_shard: Callable[[Path], None]) -> None:
    """Write a clip's wav + shard into its staging folder, validate that folder as a shard directory
    (the checks of ``hdtf3d validate``), then move them into ``out_dir`` (wav first, the shard last: a
    present shard means a complete clip).

    An invalid result raises ShardError naming the first problem and leaves nothing in ``out_dir``
    (``out_dir`` itself is removed again when this call created it).
    """
    created = not out_dir.exists()
    try:
        staging = _fresh_staging(out_dir, clip_id)
    except OSError as exc:
        raise ShardError(out_dir, f"cannot create the staging folder: {exc.strerror or exc}") from exc
    shard, wav_path = staging / f"{clip_id}.parquet", staging / f"{clip_id}.wav"
    published = False
    try:
        if wav is not None:
            atomic_write_bytes(wav_path, wav)
        write_shard(shard)
        entry = manifest_entry(shard, wav_path if wav is not None else None, None)
        update_manifest(staging, {clip_id: entry})
        report = validate_dir(staging)
        if not report.ok:
            why = f"refusing to publish an invalid shard: {report.problems[0]}"
            raise ShardError(out_dir / shard.name, why)
        if wav is not None:
            os.replace(wav_path, out_dir / wav_path.name)
        else:  # a re-tracked clip that has no audio now must not keep an older wav
            (out_dir / wav_path.name).unlink(missing_ok=True)
        os.replace(shard, out_dir / shard.name)
        fsync_path(out_dir)
        published = True
    except OSError as exc:
        raise ShardError(out_dir / shard.name, f"cannot publish the clip: {exc.strerror or exc}") from exc
    finally:
        for leftover in (shard, wav_path, staging / MANIFEST_NAME, staging / LOCK_NAME):
            with contextlib.suppress(OSError):
                leftover.unlink(missing_ok=True)
        with contextlib.suppress(OSError):  # not empty (a crashed temp write): the next run cleans it
            staging.rmdir()
        if created and not published:
            with contextlib.suppress(OSError):  # only when empty: never remove anything else
                out_dir.rmdir()

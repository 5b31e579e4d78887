"""Publishing a clip into a dataset folder: stage, validate as a dataset folder, then move into place.

The clip is staged in its own hidden folder ``<out>/.incoming-<clip_id>/`` as a complete one-clip v2
dataset folder (``frames/`` shard, ``audio/`` wav, manifest, card).
:func:`hdtf3d.shards.validate.validate_dir` — the checks of ``hdtf3d validate`` — must accept that folder
before anything is moved into ``<out>``; so a published clip always passes ``hdtf3d validate`` (audio vs
frames, checksums, metadata, every frame).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from hdtf3d.errors import ShardError
from hdtf3d.shards.card import write_card
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import LOCK_NAME, manifest_entry, update_manifest
from hdtf3d.shards.validate import validate_dir
from hdtf3d.shards.writer import atomic_write_bytes, fsync_path

STAGING_PREFIX = ".incoming-"  #: per-clip staging folder ``<out>/.incoming-<clip_id>/`` (hidden)


def staging_dir(out_dir: Path, clip_id: str) -> Path:
    """The clip's own staging folder (one per clip, so parallel workers never share one)."""
    return out_dir / f"{STAGING_PREFIX}{clip_id}"


def _fresh_staging(out_dir: Path, clip_id: str) -> ShardLayout:
    """Create the clip's staging folder (a v2 layout), emptied of what a killed earlier run left there."""
    staging = staging_dir(out_dir, clip_id)
    if staging.is_dir():
        shutil.rmtree(staging)
    stage = ShardLayout(staging, 2)
    for folder in (stage.frames_dir, stage.audio_dir):
        folder.mkdir(parents=True)
    return stage


def _remove_empty(*folders: Path) -> None:
    for folder in folders:
        with contextlib.suppress(OSError):  # only when empty: never remove anything else
            folder.rmdir()


def publish_clip(
    out_dir: Path,
    clip_id: str,
    wav: bytes | None,
    write_shard: Callable[[Path], None],
    layout: ShardLayout | None = None,
) -> None:
    """Write a clip's wav + shard into its staging folder, validate that folder as a dataset folder
    (the checks of ``hdtf3d validate``), then move them into the dataset folder ``out_dir`` (``audio/``
    first, ``frames/`` last: a present shard means a complete clip).

    An invalid result raises ShardError naming the first problem and leaves nothing in ``out_dir``
    (``out_dir`` and its ``frames/``/``audio/`` are removed again when this call created them). ``layout``
    overrides where the files go (default: the v2 layout of ``out_dir``; ``hdtf3d animate`` writes a lone
    shard and its wav side by side with ``ShardLayout(dir, 1)``).
    """
    target = layout or ShardLayout.for_writing(out_dir, create=False)
    final_shard, final_wav = target.shard(clip_id), target.wav(clip_id)
    created = [p for p in (out_dir, target.frames_dir, target.audio_dir) if not p.exists()]
    try:
        stage = _fresh_staging(out_dir, clip_id)
    except OSError as exc:
        raise ShardError(out_dir, f"cannot create the staging folder: {exc.strerror or exc}") from exc
    shard, wav_path = stage.shard(clip_id), stage.wav(clip_id)
    published = False
    try:
        if wav is not None:
            atomic_write_bytes(wav_path, wav)
        write_shard(shard)
        entry = manifest_entry(shard, wav_path if wav is not None else None, None)
        update_manifest(stage.root, {clip_id: entry})
        write_card(stage.root)
        report = validate_dir(stage.root)
        if not report.ok:
            raise ShardError(final_shard, f"refusing to publish an invalid shard: {report.problems[0]}")
        for folder in (target.frames_dir, target.audio_dir):
            folder.mkdir(parents=True, exist_ok=True)
        if wav is not None:
            os.replace(wav_path, final_wav)
            fsync_path(final_wav.parent)
        else:  # a re-tracked clip that has no audio now must not keep an older wav
            final_wav.unlink(missing_ok=True)
        os.replace(shard, final_shard)
        fsync_path(final_shard.parent)
        published = True
    except OSError as exc:
        raise ShardError(final_shard, f"cannot publish the clip: {exc.strerror or exc}") from exc
    finally:
        for leftover in (shard, wav_path, stage.manifest, stage.root / LOCK_NAME, stage.card):
            with contextlib.suppress(OSError):
                leftover.unlink(missing_ok=True)
        # not empty (a crashed temp write): the next run cleans it
        _remove_empty(stage.frames_dir, stage.audio_dir, stage.root)
        if not published:
            _remove_empty(*reversed(created))

"""Publishing a clip into a shard directory: stage, validate, then move into place."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path

from hdtf3d.errors import ShardError
from hdtf3d.shards.validate import validate_shard
from hdtf3d.shards.writer import atomic_write_bytes, fsync_path

STAGING_PREFIX = ".incoming-"  #: per-clip staging folder ``<out>/.incoming-<clip_id>/`` (hidden)


def staging_dir(out_dir: Path, clip_id: str) -> Path:
    """The clip's own staging folder (one per clip, so parallel workers never share one)."""
    return out_dir / f"{STAGING_PREFIX}{clip_id}"


def publish_clip(out_dir: Path, clip_id: str, wav: bytes | None, write_shard: Callable[[Path], None]) -> None:
    """Write a clip's wav + shard into a hidden staging folder, validate them there, then move them
    into ``out_dir`` (wav first, the shard last: a present shard means a complete clip).

    An invalid result raises ShardError and leaves nothing in ``out_dir``.
    """
    staging = staging_dir(out_dir, clip_id)
    staging.mkdir(parents=True, exist_ok=True)
    shard, wav_path = staging / f"{clip_id}.parquet", staging / f"{clip_id}.wav"
    try:
        if wav is not None:
            atomic_write_bytes(wav_path, wav)
        write_shard(shard)
        problems = validate_shard(shard)
        if problems:
            raise ShardError(out_dir / shard.name, f"refusing to publish an invalid shard: {problems[0]}")
        if wav is not None:
            os.replace(wav_path, out_dir / wav_path.name)
        else:  # a re-tracked clip that has no audio now must not keep an older wav
            (out_dir / wav_path.name).unlink(missing_ok=True)
        os.replace(shard, out_dir / shard.name)
        fsync_path(out_dir)
    except OSError as exc:
        raise ShardError(out_dir / shard.name, f"cannot publish the clip: {exc.strerror or exc}") from exc
    finally:
        for leftover in (shard, wav_path):
            leftover.unlink(missing_ok=True)
        with contextlib.suppress(OSError):  # not empty (a crashed temp write): the next run cleans it
            staging.rmdir()

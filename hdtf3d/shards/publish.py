"""Publishing a clip into a shard directory: stage, validate, then move into place."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from hdtf3d.errors import ShardError
from hdtf3d.shards.validate import validate_shard
from hdtf3d.shards.writer import atomic_write_bytes, fsync_dir

STAGING_DIR = ".incoming"


def publish_clip(out_dir: Path, clip_id: str, wav: bytes | None, write_shard: Callable[[Path], None]) -> None:
    """Write a clip's wav + shard into a hidden staging folder, validate them there, then move them
    into ``out_dir`` (wav first, the shard last: a present shard means a complete clip).

    An invalid result raises ShardError and leaves nothing in ``out_dir``.
    """
    staging = out_dir / STAGING_DIR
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
        os.replace(shard, out_dir / shard.name)
        fsync_dir(out_dir)
    finally:
        for leftover in (shard, wav_path):
            leftover.unlink(missing_ok=True)

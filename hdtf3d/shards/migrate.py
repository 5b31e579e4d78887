"""Convert a version-1 (flat) dataset folder into a version-2 folder without re-tracking.

Per clip: the v1 shard is read, every column is reshaped to its v2 shape (flat vectors become nested
lists, ``light_sh`` 27 -> (9, 3); the values are the same float32 bits), optional v2 columns that v1 did
not have are null, and the shard is rewritten with the v2 writer under ``frames/``; the wav is copied
byte for byte to ``audio/``. The footer keeps every v1 key and gains ``migrated_from`` (the original
file's schema version, sha256 and config hash); a ``config_hash`` made by tracking is restated for schema
v2 (:func:`hdtf3d.shards.config_hash.restated_hash`), so ``hdtf3d dataset`` resumed on the migrated
folder with the same config and assets skips those clips instead of re-tracking them. Split, speaker
and the manifest's other top-level keys carry over; the manifest and the card are generated as for a
fresh run. Same input folder -> byte-identical output.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.checksums import sha256_file
from hdtf3d.errors import ShardError
from hdtf3d.shards.card import write_card
from hdtf3d.shards.config_hash import restated_hash
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import LOCK_NAME, load_manifest, manifest_entry, update_manifest
from hdtf3d.shards.reader import Shard, read_shard
from hdtf3d.shards.schema import FrameSchema, load_schema
from hdtf3d.shards.validate import validate_dir
from hdtf3d.shards.writer import ROW_GROUP_ROWS, ShardWriter

AUTO_KEYS = ("schema_version", "num_frames")  # the v2 writer fills these


def _v2_columns(shard: Shard, schema: FrameSchema) -> dict[str, Any]:
    """Every v2 column from a v1 shard, reshaped ``(N, *v2 shape)``; None where v1 stored nulls/nothing."""
    cols: dict[str, Any] = {}
    for spec in schema.columns:
        present = spec.name in shard.table.column_names and shard.schema.has_column(spec.name)
        if not present or shard.table.column(spec.name).null_count == shard.num_frames:
            if not spec.optional:
                raise ShardError(shard.path, f"v2 column '{spec.name}' has no source in schema v1")
            cols[spec.name] = None
            continue
        if shard.table.column(spec.name).null_count:
            raise ShardError(shard.path, f"column '{spec.name}' is partly null: cannot migrate it exactly")
        values = shard.array(spec.name)
        cols[spec.name] = list(values) if spec.dtype == "string" else np.reshape(values, (-1, *spec.shape))
    return cols


def migrate_shard(src: Path, dst: Path, schema: FrameSchema | None = None) -> Path:
    """Rewrite the v1 shard ``src`` as the v2 shard ``dst`` (same rows, values and footer keys)."""
    schema = schema or load_schema()
    shard = read_shard(src)
    if shard.schema.version != 1:
        raise ShardError(src, f"schema v{shard.schema.version} shard: only v1 shards are migrated")
    meta = {k: v for k, v in shard.metadata.items() if k not in AUTO_KEYS}
    meta["migrated_from"] = {
        "schema_version": 1,
        "parquet_sha256": sha256_file(src),
        "config_hash": shard.metadata.get("config_hash"),
    }
    restated = restated_hash(shard.metadata, schema.version)  # same config + assets: resume skips the clip
    if restated is not None:
        meta["config_hash"] = restated
    cols = _v2_columns(shard, schema)
    with ShardWriter(dst, meta, schema) as writer:
        for start in range(0, shard.num_frames, ROW_GROUP_ROWS):
            stop = start + ROW_GROUP_ROWS
            writer.write_batch({k: None if v is None else v[start:stop] for k, v in cols.items()})
    return dst


def migrate_dir(src_dir: Path, out_dir: Path) -> dict[str, Any]:
    """Convert the v1 folder ``src_dir`` into a new v2 folder ``out_dir``; returns a JSON summary.

    ``src_dir`` must validate (``hdtf3d validate``) so nothing broken is carried over; ``out_dir`` must not
    exist or be empty. The result is validated before returning (ShardError naming the first problem).
    """
    src_dir, out_dir = Path(src_dir), Path(out_dir)
    src = ShardLayout.of(src_dir)
    if src.version != 1:
        raise ShardError(src_dir, f"not a version-1 folder (layout v{src.version}): nothing to migrate")
    report = validate_dir(src_dir)
    if not report.ok:
        raise ShardError(src_dir, f"fix the v1 folder first (hdtf3d validate): {report.problems[0]}")
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise ShardError(out_dir, "output folder exists and is not empty")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    work = out_dir.parent / f".{out_dir.name}.migrating-{os.getpid()}"  # renamed into place when valid
    shutil.rmtree(work, ignore_errors=True)
    try:
        summary = _migrate_into(src, work)
        if out_dir.exists():
            out_dir.rmdir()
        os.replace(work, out_dir)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"ok": True, "source": str(src_dir), "output": str(out_dir), **summary}


def _migrate_into(src: ShardLayout, out_dir: Path) -> dict[str, int]:
    """Write the v2 folder into the (new) ``out_dir`` and validate it; ``{"clips", "frames"}``."""
    out_dir.mkdir()
    dst = ShardLayout.for_writing(out_dir)
    old = load_manifest(src.root)
    schema = load_schema()
    entries: dict[str, dict[str, Any] | None] = {}
    frames = 0
    for clip_id in sorted(old["clips"]):
        entry = old["clips"][clip_id]
        shard = migrate_shard(src.shard(clip_id), dst.shard(clip_id), schema)
        wav: Path | None = None
        if entry["wav_sha256"] is not None:
            wav = dst.wav(clip_id)
            shutil.copyfile(src.wav(clip_id), wav)
        new = manifest_entry(shard, wav, entry["split"], entry.get("speaker"))
        frames += new["rows"]
        entries[clip_id] = new
    top = {k: v for k, v in old.items() if k not in ("clips", "schema_version")}
    update_manifest(out_dir, entries, top_level=top)
    (out_dir / LOCK_NAME).unlink()  # a fresh folder nobody else writes: no lock file left behind
    write_card(out_dir)
    check = validate_dir(out_dir)
    if not check.ok:
        raise ShardError(out_dir, f"migrated folder does not validate: {check.problems[0]}")
    return {"clips": len(entries), "frames": frames}

"""Per-frame shards: the schema (loaded from ``schemas/``), folder layout, atomic writer, reader, manifest,
dataset card and validation."""

from hdtf3d.shards.card import render_card, write_card
from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.layout import ShardLayout, layout_of_shard, shard_paths, wav_for_shard
from hdtf3d.shards.manifest import clip_entry, load_manifest, manifest_entry, update_manifest
from hdtf3d.shards.reader import Shard, open_shard_dataset, read_shard
from hdtf3d.shards.schema import ColumnSpec, FrameSchema, load_schema
from hdtf3d.shards.validate import Problem, ValidationReport, validate_dir, validate_shard
from hdtf3d.shards.writer import ShardWriter, atomic_write_bytes

__all__ = [
    "ColumnSpec",
    "FrameSchema",
    "Problem",
    "Shard",
    "ShardLayout",
    "ShardWriter",
    "ValidationReport",
    "atomic_write_bytes",
    "clip_entry",
    "empty_columns",
    "layout_of_shard",
    "load_manifest",
    "load_schema",
    "manifest_entry",
    "open_shard_dataset",
    "read_shard",
    "render_card",
    "shard_paths",
    "update_manifest",
    "validate_dir",
    "validate_shard",
    "wav_for_shard",
    "write_card",
]

"""Per-frame shards: the schema (loaded from ``schemas/``), atomic writer, reader, manifest and validation."""

from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.manifest import load_manifest, manifest_entry, update_manifest
from hdtf3d.shards.reader import Shard, open_shard_dataset, read_shard
from hdtf3d.shards.schema import ColumnSpec, FrameSchema, load_schema
from hdtf3d.shards.validate import Problem, ValidationReport, validate_dir, validate_shard
from hdtf3d.shards.writer import ShardWriter, atomic_write_bytes

__all__ = [
    "ColumnSpec",
    "FrameSchema",
    "Problem",
    "Shard",
    "ShardWriter",
    "ValidationReport",
    "atomic_write_bytes",
    "empty_columns",
    "load_manifest",
    "load_schema",
    "manifest_entry",
    "open_shard_dataset",
    "read_shard",
    "update_manifest",
    "validate_dir",
    "validate_shard",
]

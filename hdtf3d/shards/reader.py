"""Read shards: the Arrow table, the file-level metadata and typed numpy views ``(N, *shape)``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from hdtf3d.errors import ShardError
from hdtf3d.shards.columns import to_numpy
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.schema import FrameSchema, load_schema

if TYPE_CHECKING:
    import pyarrow.dataset as ds


def open_parquet(path: Path) -> pq.ParquetFile:
    """Open a Parquet file with page-checksum verification; ShardError when it is unreadable/truncated."""
    try:
        return pq.ParquetFile(str(path), page_checksum_verification=True)
    except (OSError, pa.ArrowException) as exc:
        raise ShardError(path, f"unreadable Parquet (truncated or corrupt): {exc}") from exc


def file_metadata(pf: pq.ParquetFile, path: Path, key: str = "hdtf3d") -> dict[str, Any]:
    """The file-level JSON stored under ``key`` in the Parquet key-value metadata."""
    from hdtf3d.bounded_json import MAX_FOOTER_BYTES, loads

    raw = (pf.metadata.metadata or {}).get(key.encode())
    if raw is None:
        raise ShardError(path, f"no '{key}' file metadata")
    if len(raw) > MAX_FOOTER_BYTES:
        raise ShardError(path, f"'{key}' file metadata is {len(raw)} bytes (at most {MAX_FOOTER_BYTES})")
    meta = loads(raw, path, what=f"'{key}' file metadata")  # bounded depth, strict JSON
    if not isinstance(meta, dict):
        raise ShardError(path, f"'{key}' file metadata is not a JSON object")
    return meta


def schema_of(meta: dict[str, Any], path: Path) -> FrameSchema:
    """The schema named by ``meta["schema_version"]`` (ShardError when missing or unknown)."""
    version = meta.get("schema_version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise ShardError(path, f"missing or invalid schema_version {version!r}")
    try:
        return load_schema(version)
    except ShardError as exc:
        raise ShardError(path, f"unknown schema version {version}") from exc


@dataclass(frozen=True)
class Shard:
    """One loaded shard.

    Attributes:
        path: the Parquet file.
        table: all rows (one per frame).
        metadata: the file-level ``hdtf3d`` JSON (fps, source, assets, identity, ...).
        schema: the schema version the file declares.
    """

    path: Path
    table: pa.Table
    metadata: dict[str, Any]
    schema: FrameSchema

    @property
    def num_frames(self) -> int:
        return self.table.num_rows

    @property
    def clip_id(self) -> str:
        return str(self.metadata["clip_id"])

    def array(self, name: str) -> np.ndarray:
        """Column ``name`` as numpy ``(N, *shape)`` (e.g. ``landmarks_px`` -> ``(N, 478, 2)`` float32).

        Absent or null optional columns give NaN.
        """
        spec = self.schema.column(name)
        if name not in self.table.column_names:
            if spec.optional and spec.is_float:
                return np.full((self.num_frames, *spec.shape), np.nan, dtype=spec.numpy_dtype)
            raise ShardError(self.path, f"column '{name}' is absent")
        try:
            return to_numpy(spec, self.table.column(name))
        except ShardError as exc:
            raise ShardError(self.path, exc.reason) from exc

    def arrays(self, names: list[str] | None = None) -> dict[str, np.ndarray]:
        """Several columns at once (default: every column present)."""
        return {n: self.array(n) for n in (names or self.table.column_names)}


def read_shard(path: Path) -> Shard:
    """Load a shard; ShardError when it is unreadable, lacks metadata or does not match its schema."""
    path = Path(path)
    pf = open_parquet(path)
    meta = file_metadata(pf, path)
    schema = schema_of(meta, path)
    problems = schema.diff(pf.schema_arrow)
    if problems:
        column, reason = problems[0]
        more = f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ShardError(path, f"schema mismatch: {column}: {reason}{more}")
    try:
        table = pf.read()
    except (OSError, pa.ArrowException) as exc:
        raise ShardError(path, f"unreadable Parquet data: {exc}") from exc
    return Shard(path=path, table=table, metadata=meta, schema=schema)


def open_shard_dataset(directory: Path, schema: FrameSchema | None = None) -> ds.Dataset:
    """A ``pyarrow.dataset`` over every shard of a dataset folder (one fragment per clip, sorted by name).

    The schema defaults to the folder's version (v1 flat folders: schema v1)."""
    layout = ShardLayout.of(directory)
    paths = layout.shards()
    if not paths:
        raise ShardError(directory, "no .parquet shards")
    schema = schema or load_schema(layout.version)
    import pyarrow.dataset as ds  # here, not at import: it pulls in pandas (~0.3 s for every command)

    return ds.dataset([str(p) for p in paths], schema=schema.arrow_schema, format="parquet")

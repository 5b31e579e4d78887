"""Atomic, streaming, deterministic shard writer.

Rows are buffered only up to one row group (``ROW_GROUP_ROWS`` frames) and streamed into a temp file
``.<name>.tmp-<pid>-<token>`` in the destination directory (never ending in ``.parquet``); on a clean
exit the file is fsynced and renamed into place, so a crash never leaves a file that looks complete.
Writer options are fixed, and row groups do not depend on the caller's batch sizes, so the same rows
and metadata always give byte-identical files.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from types import TracebackType
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from hdtf3d.errors import ShardError
from hdtf3d.shards.columns import ColumnBatch, empty_columns, to_record_batch
from hdtf3d.shards.layout import TEMP_MARKER, is_temp_name
from hdtf3d.shards.schema import FrameSchema, load_schema

__all__ = ["ShardWriter", "atomic_write_bytes", "empty_columns", "is_temp_name", "temp_path_for"]

ROW_GROUP_ROWS = 256  # frames per Parquet row group (a few MB): the writer's only buffering
WRITER_OPTIONS: dict[str, Any] = {
    "version": "2.6",
    "compression": "zstd",
    "compression_level": 3,
    "use_dictionary": ["clip_id"],
    "write_statistics": True,
    "data_page_version": "1.0",
    "write_page_checksum": True,  # CRC32 per page: flipped bytes are detected on read
    "store_schema": True,  # keeps fixed_size_list types and field metadata for Arrow readers
}
AUTO_METADATA = ("schema_version", "num_frames")  # filled by the writer


def temp_path_for(path: Path) -> Path:
    """A unique temp path next to ``path`` whose name does not end in ``.parquet``/``.wav``/``.json``."""
    return path.with_name(f".{path.name}{TEMP_MARKER}{os.getpid()}-{secrets.token_hex(4)}")


def fsync_path(path: Path) -> None:
    """Flush a file's data, or a directory's entries (after a rename), to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: temp file in the same directory, fsync, rename, fsync dir."""
    path = Path(path)
    tmp = temp_path_for(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ShardError(path, f"cannot write: {exc.strerror or exc}") from exc
    except BaseException:  # Ctrl-C / SIGTERM (hdtf3d.interrupts): no temp file left behind
        tmp.unlink(missing_ok=True)
        raise
    fsync_path(path.parent)


def encode_metadata(metadata: dict[str, Any], where: Path | str) -> bytes:
    """Canonical JSON of the file-level metadata (sorted keys, no NaN): deterministic bytes."""
    try:
        return json.dumps(metadata, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise ShardError(where, f"metadata is not strict JSON: {exc}") from exc


class ShardWriter:
    """Stream frames of one clip into a shard file named ``<clip_id>.parquet``.

    Usage::

        with ShardWriter(ShardLayout(out_dir).shard(clip_id), metadata) as writer:
            for batch in batches:
                writer.write_batch(batch)  # {name: (B, *shape)}

    ``metadata`` must hold every key of the schema's ``file_metadata.required`` except ``schema_version``
    and ``num_frames``, which the writer fills (when given they must match); ``metadata["clip_id"]`` must
    equal the file stem. :meth:`update_metadata` changes keys before the file is closed (e.g. the clip
    identity, known only at the end). On an exception inside the block the temp file is removed and
    nothing is left behind.
    """

    def __init__(self, path: Path, metadata: dict[str, Any], schema: FrameSchema | None = None) -> None:
        self.path = Path(path)
        self.schema = schema or load_schema()
        if self.path.suffix != ".parquet":
            raise ShardError(self.path, "shard files must end in .parquet")
        if not self.path.parent.is_dir():
            raise ShardError(self.path, "output directory does not exist")
        self.metadata: dict[str, Any] = dict(metadata)
        self._check_metadata()
        self._tmp: Path | None = None
        self._writer: pq.ParquetWriter | None = None
        self._pending: list[pa.RecordBatch] = []
        self._pending_rows = 0
        self.num_frames = 0

    def _check_metadata(self) -> None:
        given = self.metadata.get("schema_version", self.schema.version)
        if given != self.schema.version:
            raise ShardError(
                self.path, f"metadata schema_version {given} != writer schema v{self.schema.version}"
            )
        missing = [
            k for k in self.schema.required_metadata if k not in self.metadata and k not in AUTO_METADATA
        ]
        if missing:
            raise ShardError(self.path, f"metadata is missing required keys {missing}")
        if self.metadata["clip_id"] != self.path.stem:
            raise ShardError(self.path, f"metadata clip_id '{self.metadata['clip_id']}' != file stem")
        encode_metadata(self.metadata, self.path)

    def __enter__(self) -> ShardWriter:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def open(self) -> None:
        """Create the temp file (done by ``__enter__``)."""
        if self._writer is not None:
            raise ShardError(self.path, "writer already open")
        self._tmp = temp_path_for(self.path)
        try:
            self._writer = pq.ParquetWriter(str(self._tmp), self.schema.arrow_schema, **WRITER_OPTIONS)
        except OSError as exc:
            raise ShardError(self.path, f"cannot create temp file: {exc}") from exc

    def update_metadata(self, updates: dict[str, Any]) -> None:
        """Change file-level metadata keys before the shard is closed."""
        self.metadata.update(updates)
        self._check_metadata()

    def write_batch(self, columns: ColumnBatch) -> None:
        """Append B frames ``{name: array (B, *shape)}`` (strings: B str; optional columns may be omitted)."""
        if self._writer is None:
            raise ShardError(self.path, "write_batch outside the writer context")
        batch = to_record_batch(columns, self.schema, str(self.path))
        self._pending.append(batch)
        self._pending_rows += batch.num_rows
        self.num_frames += batch.num_rows
        if self._pending_rows >= ROW_GROUP_ROWS:
            self._flush(final=False)

    def _flush(self, final: bool) -> None:
        assert self._writer is not None
        table = pa.Table.from_batches(self._pending, schema=self.schema.arrow_schema)
        start = 0
        while table.num_rows - start >= ROW_GROUP_ROWS or (final and start < table.num_rows):
            rows = min(ROW_GROUP_ROWS, table.num_rows - start)
            group = table.slice(start, rows).combine_chunks()
            self._writer.write_table(group, row_group_size=ROW_GROUP_ROWS)
            start += rows
        rest = table.slice(start).combine_chunks()
        self._pending = rest.to_batches() if rest.num_rows else []
        self._pending_rows = rest.num_rows

    def close(self) -> Path:
        """Flush, write the metadata footer, fsync and rename into place; returns the final path."""
        if self._writer is None or self._tmp is None:
            raise ShardError(self.path, "writer is not open")
        try:
            if self.num_frames == 0:
                raise ShardError(self.path, "no frames written")
            given = self.metadata.get("num_frames", self.num_frames)
            if given != self.num_frames:
                raise ShardError(self.path, f"metadata num_frames {given} != {self.num_frames} rows written")
            self.metadata.update(schema_version=self.schema.version, num_frames=self.num_frames)
            self._flush(final=True)
            payload = encode_metadata(self.metadata, self.path)
            self._writer.add_key_value_metadata({self.schema.metadata_key: payload.decode()})
            self._writer.close()
            self._writer = None
            fsync_path(self._tmp)
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self.abort()
            raise ShardError(self.path, f"cannot write: {exc}") from exc
        except BaseException:
            self.abort()
            raise
        self._tmp = None
        fsync_path(self.path.parent)
        return self.path

    def abort(self) -> None:
        """Discard everything written so far (temp file removed); the final path is untouched."""
        if self._writer is not None:
            try:
                self._writer.close()
            except (OSError, pa.ArrowException):
                pass  # the file is being discarded; a failed close only matters for the temp we delete
            self._writer = None
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None
        self._pending = []
        self._pending_rows = 0

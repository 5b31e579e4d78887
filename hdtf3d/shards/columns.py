"""Conversions between numpy column batches ``{name: (B, *shape)}`` and Arrow arrays of the frame schema."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from hdtf3d.errors import ShardError
from hdtf3d.shards.schema import ColumnSpec, FrameSchema, load_schema

ColumnBatch = Mapping[str, Any]  # name -> (B, *shape) array-like (strings: sequence of str); None = null


def empty_columns(
    n: int, schema: FrameSchema | None = None, include_optional: bool = False
) -> dict[str, np.ndarray]:
    """A schema-complete batch of ``n`` frames for later stages to fill in.

    Float columns are NaN (the schema's "missing" convention), booleans False, integers 0
    (``frame_index`` is ``arange(n)``, ``num_faces`` is -1), strings empty.

    Args:
        n: number of frames B.
        schema: the frame schema (default: the current version).
        include_optional: also create optional columns (NaN-filled instead of null).

    Returns:
        ``{name: array (n, *shape)}`` for every (required) schema column.
    """
    schema = schema or load_schema()
    out: dict[str, np.ndarray] = {}
    for spec in schema.columns:
        if spec.optional and not include_optional:
            continue
        shape = (n, *spec.shape)
        if spec.dtype == "string":
            out[spec.name] = np.full(shape, "", dtype=object)
        elif spec.is_float:
            out[spec.name] = np.full(shape, np.nan, dtype=spec.numpy_dtype)
        else:
            out[spec.name] = np.zeros(shape, dtype=spec.numpy_dtype)
    if "frame_index" in out:
        out["frame_index"] = np.arange(n, dtype=out["frame_index"].dtype)
    if "num_faces" in out:
        out["num_faces"][:] = -1
    return out


def _batch_length(columns: ColumnBatch, where: str) -> int:
    lengths = {}
    for name, value in columns.items():
        if value is None:
            continue
        if isinstance(value, str) or np.ndim(value) == 0:
            raise ShardError(where, f"column '{name}': expected a batch (B, ...), got a scalar")
        lengths[name] = len(value)
    if not lengths:
        raise ShardError(where, "empty batch: no columns given")
    if len(set(lengths.values())) != 1:
        raise ShardError(where, f"columns have different lengths: {lengths}")
    return next(iter(lengths.values()))


def _numeric(spec: ColumnSpec, value: Any, n: int, where: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != (n, *spec.shape):
        raise ShardError(where, f"column '{spec.name}': shape {arr.shape}, expected {(n, *spec.shape)}")
    target = spec.numpy_dtype
    if spec.dtype == "bool":
        if arr.dtype != np.bool_:
            raise ShardError(where, f"column '{spec.name}': dtype {arr.dtype}, expected bool")
        return arr
    if not np.can_cast(arr.dtype, target, casting="same_kind"):
        raise ShardError(where, f"column '{spec.name}': dtype {arr.dtype} cannot be stored as {target}")
    if np.issubdtype(target, np.integer) and arr.size:
        info = np.iinfo(target)
        if arr.min() < info.min or arr.max() > info.max:
            raise ShardError(where, f"column '{spec.name}': values outside the {target} range")
    return np.ascontiguousarray(arr, dtype=target)


def to_arrow(spec: ColumnSpec, value: Any, n: int, where: str = "") -> pa.Array:
    """One column of B rows as an Arrow array of the schema's type (``None``: nulls, optional only)."""
    field = spec.arrow_field()
    if value is None:
        if not spec.may_be_null:
            raise ShardError(where, f"column '{spec.name}' is required")
        return pa.nulls(n, field.type)
    if spec.dtype == "string":
        items = (
            list(np.asarray(value, dtype=object).reshape(-1)) if not isinstance(value, Sequence) else value
        )
        if len(items) != n or not all(isinstance(s, str) for s in items):
            raise ShardError(where, f"column '{spec.name}': expected {n} strings")
        return pa.array(list(items), type=pa.string())
    arr = _numeric(spec, value, n, where)
    if not spec.is_vector:
        return pa.array(arr, type=field.type)
    sizes = spec.shape if spec.nested else (spec.size,)
    out: pa.Array = pa.array(arr.reshape(-1), type=pa.from_numpy_dtype(arr.dtype))
    for size in reversed(sizes):
        out = pa.FixedSizeListArray.from_arrays(out, size)
    return out


def leaf_values(arr: pa.Array) -> pa.Array:
    """The innermost values of a (nested) ``fixed_size_list`` array, respecting slices (``len * size``)."""
    while pa.types.is_fixed_size_list(arr.type):
        k = arr.type.list_size
        arr = arr.values.slice(arr.offset * k, len(arr) * k)
    return arr


def to_record_batch(columns: ColumnBatch, schema: FrameSchema, where: str = "") -> pa.RecordBatch:
    """Validate and convert ``{name: (B, *shape)}`` into a RecordBatch of ``schema.arrow_schema``.

    Unknown column names and missing required columns raise ShardError; omitted optional columns are null.
    """
    unknown = sorted(set(columns) - set(schema.names))
    if unknown:
        raise ShardError(where, f"columns not in schema v{schema.version}: {unknown}")
    missing = [c.name for c in schema.columns if not c.may_be_null and columns.get(c.name) is None]
    if missing:
        raise ShardError(where, f"missing required columns: {missing}")
    n = _batch_length(columns, where)
    arrays = [to_arrow(spec, columns.get(spec.name), n, where) for spec in schema.columns]
    return pa.RecordBatch.from_arrays(arrays, schema=schema.arrow_schema)


def to_numpy(spec: ColumnSpec, column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """An Arrow column as numpy ``(N, *spec.shape)``; null float rows become NaN; an optional integer or
    boolean column that is null in every row (written by a tool that does not fill it, e.g. ``shot_index``
    of ``animate``) reads as -1 / False; other nulls: ShardError."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    n = len(arr)
    if spec.dtype == "string":
        return np.asarray(arr.to_pylist(), dtype=object)
    if arr.null_count and not spec.is_float:
        if spec.may_be_null and arr.null_count == n and not spec.is_vector:
            return np.full(n, False if spec.dtype == "bool" else -1, dtype=spec.numpy_dtype)
        raise ShardError(None, f"column '{spec.name}' has {arr.null_count} null rows")
    if not spec.is_vector:
        out = arr.to_numpy(zero_copy_only=False)
        return out.astype(spec.numpy_dtype, copy=False)
    values = leaf_values(arr)
    if len(values) != n * spec.size:
        raise ShardError(None, f"column '{spec.name}': {len(values)} values, expected {n} x {spec.size}")
    out = values.to_numpy(zero_copy_only=False).astype(spec.numpy_dtype, copy=False).reshape(n, *spec.shape)
    if arr.null_count:
        out = out.copy()
        out[arr.is_null().to_numpy(zero_copy_only=False)] = np.nan
    return out

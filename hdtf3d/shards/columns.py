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


# Arrow arrays are made from their buffers, without pa.array: any pa.array call makes pyarrow import
# pandas (~0.3 s of every `hdtf3d track`); the values, and so the Parquet bytes, are the same.


def _flat(arr: np.ndarray, typ: pa.DataType) -> pa.Array:
    """A 1-D numpy array (no nulls; NaN stays a value) as an Arrow array of ``typ``, its own dtype."""
    if pa.types.is_boolean(typ):
        data = np.packbits(arr.astype(bool), bitorder="little")  # Arrow's bit order, zero padding
    elif pa.from_numpy_dtype(arr.dtype) == typ:
        data = np.ascontiguousarray(arr)
    else:
        raise ValueError(f"numpy {arr.dtype} is not Arrow {typ}")
    return pa.Array.from_buffers(typ, len(arr), [None, pa.py_buffer(data)])


def _strings(items: Sequence[str]) -> pa.Array:
    """Python strings as an Arrow ``string`` array (int32 offsets, UTF-8 data, no nulls)."""
    encoded = [s.encode("utf-8") for s in items]
    offsets = np.zeros(len(encoded) + 1, dtype=np.int32)
    np.cumsum([len(b) for b in encoded], out=offsets[1:])
    return pa.Array.from_buffers(pa.string(), len(encoded), [None, pa.py_buffer(offsets),
                                                             pa.py_buffer(b"".join(encoded))])  # fmt: skip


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
        return _strings(items)
    arr = _numeric(spec, value, n, where)
    if not spec.is_vector:
        return _flat(arr, field.type)
    sizes = spec.shape if spec.nested else (spec.size,)
    out: pa.Array = _flat(arr.reshape(-1), pa.from_numpy_dtype(arr.dtype))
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


_NUMPY_OF = {str(pa.from_numpy_dtype(np.dtype(t))): np.dtype(t) for t in
             ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "uint16",
              "uint32", "uint64")}  # fmt: skip


def _bits(buffer: pa.Buffer | None, offset: int, n: int, fill: bool) -> np.ndarray:
    """``n`` bits of an Arrow bitmap from bit ``offset`` as bools (``fill`` where there is no bitmap)."""
    if buffer is None:
        return np.full(n, fill)
    bits = np.unpackbits(np.frombuffer(buffer, dtype=np.uint8), bitorder="little", count=offset + n)
    return bits[offset:].astype(bool)


def null_mask(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """``(N,)`` bool: True where the column is null."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if arr.null_count == 0:
        return np.zeros(len(arr), dtype=bool)
    if pa.types.is_null(arr.type):
        return np.ones(len(arr), dtype=bool)
    return ~_bits(arr.buffers()[0], arr.offset, len(arr), True)


def _values(arr: pa.Array) -> np.ndarray:
    """A numeric or boolean Arrow array as numpy in its own dtype (a float's null rows: NaN), read from
    its buffers: ``Array.to_numpy`` would import pandas."""
    data = arr.buffers()[1]
    if pa.types.is_boolean(arr.type):
        out = _bits(data, arr.offset, len(arr), False)
    elif data is None or len(arr) == 0:
        out = np.zeros(len(arr), dtype=_NUMPY_OF[str(arr.type)])
    else:
        dtype = _NUMPY_OF[str(arr.type)]
        out = np.frombuffer(data, dtype=dtype, count=len(arr), offset=arr.offset * dtype.itemsize)
    if arr.null_count and out.dtype.kind == "f":
        out = np.where(null_mask(arr), np.nan, out)
    return out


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
        return _values(arr).astype(spec.numpy_dtype, copy=False)
    values = leaf_values(arr)
    if len(values) != n * spec.size:
        raise ShardError(None, f"column '{spec.name}': {len(values)} values, expected {n} x {spec.size}")
    out = _values(values).astype(spec.numpy_dtype, copy=False).reshape(n, *spec.shape)
    if arr.null_count:
        out = out.copy()
        out[null_mask(arr)] = np.nan
    return out

"""hdtf3d.shards.columns builds and reads Arrow arrays from their buffers (issue 25: pyarrow's
``pa.array`` and ``Array.to_numpy`` import pandas, ~0.3 s per process). Same arrays, same values."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from hdtf3d.shards.columns import null_mask, to_arrow, to_numpy
from hdtf3d.shards.schema import load_schema

SCHEMA = load_schema()
N = 23


def _value(spec, rng: np.random.Generator):  # type: ignore[no-untyped-def]
    shape = (N, *spec.shape)
    if spec.dtype == "string":
        return [["", "a", "clip_ü", "x" * 40][i % 4] for i in range(N)]
    if spec.dtype == "bool":
        return rng.random(shape) < 0.5
    if spec.dtype.startswith("int"):
        return rng.integers(-5, 200, size=shape).astype(spec.numpy_dtype)
    return rng.normal(size=shape).astype(spec.numpy_dtype)


def _reference(spec, value) -> pa.Array:  # type: ignore[no-untyped-def]
    """What pa.array makes of the same column (the previous implementation)."""
    if spec.dtype == "string":
        return pa.array(list(value), type=pa.string())
    arr = np.asarray(value)
    if not spec.is_vector:
        return pa.array(arr, type=spec.arrow_field().type)
    out = pa.array(arr.reshape(-1), type=pa.from_numpy_dtype(arr.dtype))
    for size in reversed(spec.shape if spec.nested else (spec.size,)):
        out = pa.FixedSizeListArray.from_arrays(out, size)
    return out


@pytest.mark.parametrize("spec", SCHEMA.columns, ids=lambda s: s.name)
def test_columns_are_the_arrays_pa_array_makes_and_read_back(spec) -> None:  # type: ignore[no-untyped-def]
    value = _value(spec, np.random.default_rng(abs(hash(spec.name)) % 2**32))
    built = to_arrow(spec, value, N)
    assert built.type == spec.arrow_field().type and built.null_count == 0
    assert built.equals(_reference(spec, value))
    if spec.is_float:  # NaN is a value, not a null (Arrow's equals never matches NaN: checked read back)
        value[np.random.default_rng(1).random(value.shape) < 0.1] = np.nan
        built = to_arrow(spec, value, N)
        assert built.null_count == 0
    back = to_numpy(spec, pa.chunked_array([built.slice(0, 10), built.slice(10)]))
    expected = np.asarray(value, dtype=object if spec.dtype == "string" else spec.numpy_dtype)
    assert np.array_equal(back, expected, equal_nan=spec.is_float)


@pytest.mark.parametrize("typ", [pa.float32(), pa.float64(), pa.int32(), pa.int16(), pa.bool_()])
def test_reading_slices_and_nulls_matches_pyarrow(typ: pa.DataType) -> None:
    from hdtf3d.shards.columns import _values

    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(0, 40))
        values = (rng.normal(size=n) * 50).astype(typ.to_pandas_dtype())
        mask = rng.random(n) < 0.3 if pa.types.is_floating(typ) else None
        arr = pa.array(values, type=typ, mask=mask)
        start = int(rng.integers(0, n + 1))
        part = arr.slice(start, int(rng.integers(0, n - start + 1)))
        assert np.array_equal(_values(part), part.to_numpy(zero_copy_only=False),
                              equal_nan=pa.types.is_floating(typ))  # fmt: skip
        assert np.array_equal(null_mask(part), part.is_null().to_numpy(zero_copy_only=False))
    assert null_mask(pa.nulls(3, pa.float32())).all() and np.isnan(_values(pa.nulls(3, pa.float32()))).all()

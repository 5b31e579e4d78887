"""Load the versioned frame schema (``schemas/frame.v<N>.json``) into typed column specs.

The JSON file is the single source of truth: column names, Arrow types, fixed vector sizes, units,
descriptions and the file-level metadata keys all come from it. Version 1 stores vector columns as one
flat Arrow ``fixed_size_list`` of ``prod(shape)`` values (``"vectors": "flat"``, the default); version 2
(``"vectors": "nested"``) nests one ``fixed_size_list`` per dimension, so ``landmarks_px`` is
``fixed_size_list<fixed_size_list<float32, 2>, 478>``. Field metadata carries ``shape`` (JSON) and, from
version 2 on, ``description`` and ``unit``.

Extending version 2: add a column object to ``schemas/frame.v2.json`` (``name``, ``type``, ``shape``,
``unit``, ``doc``, ``optional``, ``nullable``, ``finite_where``) or a documented key to
``file_metadata.keys``; nothing
here changes.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from hdtf3d.errors import ShardError

SHAPE_KEY = b"shape"  # field-metadata key holding the JSON shape, e.g. b"[478, 2]"
DESCRIPTION_KEY = b"description"  # field-metadata key holding the column's doc (v2)
UNIT_KEY = b"unit"  # field-metadata key holding the column's unit (v2), e.g. b"px"
CURRENT_VERSION = 2  # the version writers produce
VERSION_KEY = b"hdtf3d.schema_version"  # schema-level metadata key holding the version as text

_ARROW_TYPES: dict[str, pa.DataType] = {
    "string": pa.string(),
    "bool": pa.bool_(),
    "int16": pa.int16(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
}


@dataclass(frozen=True)
class ColumnSpec:
    """One column of the frame schema.

    Attributes:
        name: column name.
        dtype: element type name ("string", "bool", "int16", "int32", "float32", "float64").
        shape: per-row shape; ``()`` for scalar columns, e.g. ``(478, 2)`` for landmarks.
        symbols: the shape as written in the JSON (size names such as ``"rotation"`` or integers).
        optional: the column may be omitted by writers (stored as nulls).
        nullable: the column may hold nulls although writers create it (``optional`` implies it;
            e.g. the encoder outputs of a landmarks-only run).
        finite_where: boolean columns (OR-ed) under which the values must be finite (floats only).
        doc: one-line description from the schema file.
        unit: unit of the values (``"px"``, ``"rad"``, ``"1"`` dimensionless, ``""`` not a quantity;
            see the schema file's ``units``); empty in version 1.
        nested: stored as one nested ``fixed_size_list`` per dimension (version 2) instead of flat.
    """

    name: str
    dtype: str
    shape: tuple[int, ...]
    symbols: tuple[str | int, ...] = ()
    optional: bool = False
    nullable: bool = False
    finite_where: tuple[str, ...] = ()
    doc: str = ""
    unit: str = ""
    nested: bool = False

    @property
    def size(self) -> int:
        """Number of values per row (``prod(shape)``, 1 for scalars)."""
        return math.prod(self.shape)

    @property
    def is_vector(self) -> bool:
        return len(self.shape) > 0

    @property
    def numpy_dtype(self) -> np.dtype:
        """The numpy dtype of the elements (``object`` for strings)."""
        return np.dtype(object) if self.dtype == "string" else np.dtype(self.dtype)

    @property
    def is_float(self) -> bool:
        return self.dtype.startswith("float")

    @property
    def arrow_type(self) -> pa.DataType:
        """Scalar type; flat ``fixed_size_list<dtype, size>`` (v1) or one nested list per dimension (v2)."""
        element = _ARROW_TYPES[self.dtype]
        if not self.is_vector:
            return element
        if not self.nested:
            return pa.list_(element, self.size)
        out = element
        for dim in reversed(self.shape):
            out = pa.list_(out, dim)
        return out

    def arrow_field(self) -> pa.Field:
        """The Arrow field with its metadata: shape (vectors), and description and unit (v2)."""
        metadata: dict[bytes, bytes] = {}
        if self.is_vector:
            metadata[SHAPE_KEY] = json.dumps(list(self.shape)).encode()
        if self.nested:
            metadata[DESCRIPTION_KEY] = self.doc.encode()
            metadata[UNIT_KEY] = self.unit.encode()
        return pa.field(self.name, self.arrow_type, nullable=self.may_be_null, metadata=metadata or None)

    @property
    def may_be_null(self) -> bool:
        """Nulls are valid in this column (optional or nullable)."""
        return self.optional or self.nullable


@dataclass(frozen=True)
class FrameSchema:
    """A loaded schema version.

    Attributes:
        version: schema version number.
        name: schema name (``hdtf3d.frame``).
        sizes: named fixed sizes, e.g. ``{"landmarks": 478, "shape": 100, ...}``.
        columns: column specs in storage order.
        metadata_key: Parquet key-value metadata key holding the file-level JSON.
        required_metadata: keys that the file-level JSON must contain.
        conventions: pixel/camera/rotation conventions (free text from the schema file).
        metadata_keys: documented file-level metadata keys ``{key: doc}`` (required and optional).
        units: the unit strings used by the columns ``{unit: meaning}``.
        doc: the schema's description.
    """

    version: int
    name: str
    sizes: dict[str, int]
    columns: list[ColumnSpec]
    metadata_key: str
    required_metadata: tuple[str, ...]
    conventions: dict[str, str] = field(default_factory=dict)
    metadata_keys: dict[str, str] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    doc: str = ""

    @functools.cached_property
    def _by_name(self) -> dict[str, ColumnSpec]:
        return {c.name: c for c in self.columns}

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.columns]

    def column(self, name: str) -> ColumnSpec:
        """The spec of column ``name``; ShardError when the schema has no such column."""
        try:
            return self._by_name[name]
        except KeyError:
            raise ShardError(None, f"schema v{self.version} has no column '{name}'") from None

    def has_column(self, name: str) -> bool:
        return name in self._by_name

    @functools.cached_property
    def arrow_schema(self) -> pa.Schema:
        """The Arrow schema of a shard (field metadata carries vector shapes)."""
        return pa.schema(
            [c.arrow_field() for c in self.columns], metadata={VERSION_KEY: str(self.version).encode()}
        )

    def rotation_columns(self) -> list[ColumnSpec]:
        """Axis-angle columns (those whose shape is the named size ``rotation``)."""
        return [c for c in self.columns if c.symbols == ("rotation",)]

    def diff(self, other: pa.Schema) -> list[tuple[str, str]]:
        """Compare a file's Arrow schema with this one: ``[(column, reason), ...]``, empty when compatible.

        Optional columns may be absent; any other difference (missing, extra, wrong type/shape) is reported.
        """
        problems: list[tuple[str, str]] = []
        present = set(other.names)
        for spec in self.columns:
            if spec.name not in present:
                if not spec.optional:
                    problems.append((spec.name, "missing column"))
                continue
            expected = spec.arrow_field()
            actual = other.field(spec.name)
            if not actual.type.equals(expected.type):
                problems.append((spec.name, f"wrong type {actual.type} (expected {expected.type})"))
            elif spec.is_vector:
                shape = (actual.metadata or {}).get(SHAPE_KEY)
                if shape is not None and json.loads(shape) != list(spec.shape):
                    problems.append(
                        (spec.name, f"wrong shape {shape.decode()} (expected {list(spec.shape)})")
                    )
        for name in other.names:
            if name not in self._by_name:
                problems.append((name, "extra column not in schema"))
        return problems


def _schema_dir() -> Path:
    """The ``schemas`` package's folder (a path, not ``importlib.resources``: that import alone costs
    ~10 ms of every command, and the package is always installed as files)."""
    import schemas

    return Path(schemas.__file__).parent


def available_versions() -> list[int]:
    """Schema versions shipped in the ``schemas`` package."""
    out = []
    for entry in _schema_dir().iterdir():
        stem = entry.name.removesuffix(".json")
        if entry.name.startswith("frame.v") and entry.name.endswith(".json") and stem[7:].isdigit():
            out.append(int(stem[7:]))
    return sorted(out)


def _resolve_shape(raw: list[str | int], sizes: dict[str, int], column: str, source: str) -> tuple[int, ...]:
    shape = []
    for dim in raw:
        if isinstance(dim, int):
            shape.append(dim)
        elif dim in sizes:
            shape.append(sizes[dim])
        else:
            raise ShardError(source, f"column '{column}' uses unknown size name '{dim}'")
    return tuple(shape)


@functools.cache
def load_schema(version: int = CURRENT_VERSION) -> FrameSchema:
    """Load ``schemas/frame.v<version>.json``; ShardError for an unknown version or a malformed file."""
    source = f"schemas/frame.v{version}.json"
    resource = _schema_dir() / f"frame.v{version}.json"
    if not resource.is_file():
        raise ShardError(source, f"unknown schema version {version} (known: {available_versions()})")
    try:
        doc = json.loads(resource.read_text(encoding="utf-8"))
        sizes = {str(k): int(v) for k, v in doc["sizes"].items()}
        vectors = doc.get("vectors", "flat")
        if vectors not in ("flat", "nested"):
            raise ShardError(source, f"'vectors' must be 'flat' or 'nested', got {vectors!r}")
        units = {str(k): str(v) for k, v in doc.get("units", {}).items()}
        columns = []
        for col in doc["columns"]:
            if col["type"] not in _ARROW_TYPES:
                raise ShardError(source, f"column '{col['name']}' has unsupported type '{col['type']}'")
            raw = list(col.get("shape", []))
            if vectors == "nested" and not ("unit" in col and col.get("doc")):
                raise ShardError(source, f"column '{col['name']}' needs a 'unit' and a 'doc'")
            columns.append(
                ColumnSpec(
                    name=col["name"],
                    dtype=col["type"],
                    shape=_resolve_shape(raw, sizes, col["name"], source),
                    symbols=tuple(raw),
                    optional=bool(col.get("optional", False)),
                    nullable=bool(col.get("nullable", False)),
                    finite_where=tuple(col.get("finite_where", ())),
                    doc=col.get("doc", ""),
                    unit=str(col.get("unit", "")),
                    nested=vectors == "nested",
                )
            )
            if units and columns[-1].unit not in units:
                raise ShardError(source, f"column '{col['name']}' has undeclared unit {col.get('unit')!r}")
        meta = doc["file_metadata"]
        schema = FrameSchema(
            version=int(doc["version"]),
            name=str(doc["name"]),
            sizes=sizes,
            columns=columns,
            metadata_key=str(meta["key"]),
            required_metadata=tuple(meta["required"]),
            conventions=dict(doc.get("conventions", {})),
            metadata_keys={str(k): str(v) for k, v in meta.get("keys", {}).items()},
            units=units,
            doc=str(doc.get("doc", "")),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ShardError(source, f"malformed schema file: {exc!r}") from exc
    documented = schema.metadata_keys
    undocumented = [k for k in schema.required_metadata if documented and k not in documented]
    if undocumented:
        raise ShardError(source, f"required metadata keys without a doc (file_metadata.keys): {undocumented}")
    if schema.version != version:
        raise ShardError(source, f"file declares version {schema.version}, expected {version}")
    if len(set(schema.names)) != len(schema.names):
        raise ShardError(source, "duplicate column names")
    for spec in schema.columns:
        for flag in spec.finite_where:
            if not schema.has_column(flag) or schema.column(flag).dtype != "bool":
                raise ShardError(source, f"column '{spec.name}': finite_where names non-bool column '{flag}'")
    return schema

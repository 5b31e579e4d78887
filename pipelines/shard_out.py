"""Assemble the schema's columns for one tracked clip and stream them to a shard."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.fitting.clip_measurements import MEASURED_COLUMNS, STORED_CODES, ClipMeasurements
from hdtf3d.fitting.clip_tail import FittedClip
from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.schema import load_schema
from hdtf3d.shards.writer import ShardWriter

#: rows per Parquet write (bounded memory for the Arrow conversion)
WRITE_ROWS = 2048


def clip_columns(
    clip_id: str, meas: ClipMeasurements, fitted: FittedClip, image_size: tuple[int, int],
    extra: dict[str, np.ndarray] | None = None,
) -> dict[str, Any]:
    """All schema columns for the clip, shaped (N, *shape): the measurements and encoder outputs
    stored as they are, the fitted columns, ``extra`` (e.g. the shot columns of
    :func:`pipelines.track_shots.shot_columns`), nulls for what was not measured."""
    schema = load_schema()
    n = meas.num_frames
    cols: dict[str, Any] = empty_columns(n, schema, include_optional=True)
    cols["clip_id"] = [clip_id] * n
    cols["frame_index"] = np.arange(n, dtype=np.int32)
    stored = {c: getattr(meas, c) for c in MEASURED_COLUMNS} | {
        c: getattr(meas.codes, c) for c in STORED_CODES
    }
    for column, value in stored.items():  # flat encoder outputs take the column's shape ((27,) -> (9, 3))
        cols[column] = np.asarray(value).reshape(n, *schema.column(column).shape)
    for column, value in (fitted.columns | (extra or {})).items():
        cols[column] = value
    cols["image_size"] = np.broadcast_to(np.asarray(image_size, np.int32), (n, 2))
    # frames with neither a measurement nor a smoother value: every float parameter is NaN
    blank = ~fitted.interpolated & ~meas.face_found
    for spec in schema.columns:
        if spec.dtype.startswith("float") and spec.name not in ("timestamp_s",):
            value = np.array(cols[spec.name], dtype=np.float32, copy=True)
            value[blank] = np.nan
            cols[spec.name] = value
    for name in fitted.null_columns:
        cols[name] = None  # not measured (e.g. encoders off): null, not a plausible number
    return cols


def write_clip_shard(
    path: Path,
    clip_id: str,
    meas: ClipMeasurements,
    fitted: FittedClip,
    image_size: tuple[int, int],
    metadata: dict[str, Any],
    extra: dict[str, np.ndarray] | None = None,
) -> None:
    """Write the clip's shard atomically, WRITE_ROWS rows at a time (``extra``: see :func:`clip_columns`)."""
    cols = clip_columns(clip_id, meas, fitted, image_size, extra)
    n = len(cols["clip_id"])
    with ShardWriter(path, metadata) as writer:
        for s in range(0, n, WRITE_ROWS):
            writer.write_batch({k: v[s : s + WRITE_ROWS] for k, v in cols.items() if v is not None})

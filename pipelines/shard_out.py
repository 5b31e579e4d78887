"""Assemble the schema's columns for one tracked clip and stream them to a shard."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.schema import load_schema
from hdtf3d.shards.writer import ShardWriter

if TYPE_CHECKING:
    from pipelines.clip_fit import FittedClip

#: rows per Parquet write (bounded memory for the Arrow conversion)
WRITE_ROWS = 2048

#: shard column <- measurement array (perception and raw encoder outputs)
_MEASURED = {
    "timestamp_s": "timestamps_s",
    "face_found": "face_found",
    "num_faces": "num_faces",
    "det_box_xyxy": "boxes_xyxy",
    "det_score": "det_scores",
    "landmarks_px": "landmarks",
    "landmark_confidence": "confidence",
    "shape": "shape",
    "pose_global": "pose_global",
    "albedo": "albedo",
    "light_sh": "light_sh",
    "cam_weak": "cam_weak",
}


def clip_columns(
    clip_id: str, arrays: dict[str, np.ndarray], fitted: FittedClip, image_size: tuple[int, int]
) -> dict[str, Any]:
    """All schema columns for the clip, shaped (N, *shape)."""
    schema = load_schema()
    n = arrays["face_found"].shape[0]
    cols: dict[str, Any] = empty_columns(n, schema, include_optional=True)
    cols["clip_id"] = [clip_id] * n
    cols["frame_index"] = np.arange(n, dtype=np.int32)
    for column, source in _MEASURED.items():  # flat encoder outputs take the column's shape ((27,) -> (9, 3))
        cols[column] = np.asarray(arrays[source]).reshape(n, *schema.column(column).shape)
    for column, value in fitted.columns.items():
        if column in cols:
            cols[column] = value
    cols["image_size"] = np.broadcast_to(np.asarray(image_size, np.int32), (n, 2))
    # frames with neither a measurement nor a smoother value: every float parameter is NaN
    blank = ~fitted.columns["interpolated"] & ~arrays["face_found"]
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
    arrays: dict[str, np.ndarray],
    fitted: FittedClip,
    image_size: tuple[int, int],
    metadata: dict[str, Any],
) -> None:
    """Write the clip's shard atomically, WRITE_ROWS rows at a time."""
    cols = clip_columns(clip_id, arrays, fitted, image_size)
    n = len(cols["clip_id"])
    with ShardWriter(path, metadata) as writer:
        for s in range(0, n, WRITE_ROWS):
            writer.write_batch({k: v[s : s + WRITE_ROWS] for k, v in cols.items() if v is not None})

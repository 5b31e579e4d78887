"""Checks of one shard file: readability, metadata, schema, then every frame's values.

Value rules (each reported per frame):
- ``frame_index`` is exactly 0..N-1 (no gaps, duplicates, out-of-order rows); ``timestamp_s`` is finite and
  strictly increasing; ``clip_id`` equals the file stem.
- No infinite floats anywhere; each float column is finite wherever one of its schema ``finite_where``
  flags (e.g. ``face_found``, ``interpolated``, ``fit_ok``) is set.
- Rotations |r| <= pi (+1e-4), focal > 0, depth (translation z) > 0, scores in [0, 1], landmarks at most
  50% of the image size outside the image, boxes not inverted, image_size matching the metadata.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from hdtf3d.errors import ShardError
from hdtf3d.shards.columns import null_mask, to_numpy
from hdtf3d.shards.problems import MAX_FRAMES_PER_CHECK, Problem, Problems
from hdtf3d.shards.reader import file_metadata, open_parquet, schema_of
from hdtf3d.shards.schema import FrameSchema

ROTATION_TOL = 1e-4  # radians beyond pi still accepted (float32 rounding of |r| = pi)
LANDMARK_MARGIN = 0.5  # landmarks may lie this fraction of the image size outside the image
UNIT_RANGE_COLUMNS = ("det_score", "landmark_confidence")


@dataclass(frozen=True)
class ShardInfo:
    """What directory-level checks need from a shard that could be read.

    Attributes:
        num_rows: rows in the file.
        metadata: the file-level JSON.
        last_timestamp_s: timestamp of the last row (NaN when unusable).
    """

    num_rows: int
    metadata: dict[str, Any]
    last_timestamp_s: float


def _check_metadata(meta: dict[str, Any], schema: FrameSchema, path: Path, out: Problems) -> None:
    for key in schema.required_metadata:
        if key not in meta:
            out.add(f"metadata.{key}", "missing required metadata key")
    if "clip_id" in meta and meta["clip_id"] != path.stem:
        out.add("metadata.clip_id", f"clip_id '{meta['clip_id']}' != file stem '{path.stem}'")
    fps = meta.get("fps")
    if "fps" in meta and not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        out.add("metadata.fps", f"fps {fps!r} is not a positive number")
    for key in ("width", "height"):
        value = meta.get(key)
        if key in meta and not (isinstance(value, int) and value > 0):
            out.add(f"metadata.{key}", f"{key} {value!r} is not a positive integer")


def _check_identity(cols: dict[str, np.ndarray], stem: str, out: Problems) -> None:
    if "clip_id" in cols:
        out.add_mask("clip_id", cols["clip_id"] != stem, f"clip_id differs from the file stem '{stem}'")
    if "frame_index" in cols:
        idx = cols["frame_index"].astype(np.int64)
        n = len(idx)
        values, counts = np.unique(idx, return_counts=True)
        for value in values[counts > 1]:
            out.add_frames("frame_index", np.flatnonzero(idx == value)[1:], f"duplicate frame_index {value}")
        out.add_mask("frame_index", (idx < 0) | (idx >= n), f"frame_index outside 0..{n - 1}")
        present = np.zeros(n, bool)
        present[idx[(idx >= 0) & (idx < n)]] = True
        missing = np.flatnonzero(~present)  # not np.setdiff1d: it imports numpy.ma (hdtf3d.order_stats)
        out.add_frames("frame_index", missing, "gap: frame_index missing")
        out.add_frames("frame_index", np.flatnonzero(np.diff(idx) < 0) + 1, "frame_index out of order")
    if "timestamp_s" in cols:
        ts = cols["timestamp_s"]
        finite = np.isfinite(ts)
        out.add_mask("timestamp_s", ~finite, "timestamp is not finite")
        out.add_mask("timestamp_s", finite & (ts < 0), "negative timestamp")
        step = np.diff(ts)
        out.add_frames(
            "timestamp_s",
            np.flatnonzero(~(step > 0) & finite[1:] & finite[:-1]) + 1,
            "timestamp not strictly increasing",
        )


def _rows_any(mask: np.ndarray) -> np.ndarray:
    """Collapse ``(N, ...)`` to ``(N,)`` with any()."""
    if mask.ndim == 1:
        return mask
    return np.asarray(mask.reshape(len(mask), -1).any(axis=1))


def _check_finite(
    cols: dict[str, np.ndarray], schema: FrameSchema, null_rows: dict[str, np.ndarray], out: Problems
) -> None:
    found = cols.get("face_found")
    interp = cols.get("interpolated")
    if found is not None and interp is not None:
        out.add_mask("interpolated", found & interp, "face_found and interpolated are both set")
    for spec in schema.columns:
        if not spec.is_float or spec.name not in cols:
            continue
        values = cols[spec.name]
        out.add_mask(spec.name, _rows_any(np.isinf(values)), "infinite value")
        nan = _rows_any(np.isnan(values)) & ~null_rows.get(spec.name, np.zeros(len(values), bool))
        reported = np.zeros(len(values), bool)
        for flag in spec.finite_where:
            if flag in cols:
                where = nan & cols[flag] & ~reported
                out.add_mask(spec.name, where, f"NaN where {flag}")
                reported |= where


def _image_size(cols: dict[str, np.ndarray], meta: dict[str, Any], out: Problems) -> np.ndarray | None:
    """Per-row (w, h) ``(N, 2)`` from the image_size column (checked against the metadata)."""
    size = cols.get("image_size")
    if size is None:
        return None
    out.add_mask("image_size", _rows_any(size <= 0), "image size not positive")
    width, height = meta.get("width"), meta.get("height")
    if isinstance(width, int) and isinstance(height, int):
        out.add_mask(
            "image_size",
            (size[:, 0] != width) | (size[:, 1] != height),
            f"image_size differs from metadata {width}x{height}",
        )
    return size.astype(np.float64)


def _check_ranges(
    cols: dict[str, np.ndarray], schema: FrameSchema, meta: dict[str, Any], out: Problems
) -> None:
    for spec in schema.rotation_columns():
        if spec.name in cols:
            norm = np.linalg.norm(cols[spec.name].astype(np.float64), axis=1)
            out.add_mask(spec.name, norm > math.pi + ROTATION_TOL, "rotation |r| > pi")
    with np.errstate(invalid="ignore"):
        if "focal_px" in cols:
            out.add_mask("focal_px", cols["focal_px"] <= 0, "focal length not positive")
        if "cam_translation" in cols:
            out.add_mask(
                "cam_translation", cols["cam_translation"][:, 2] <= 0, "translation z (depth) not positive"
            )
        if "reprojection_px" in cols:
            out.add_mask("reprojection_px", cols["reprojection_px"] < 0, "negative reprojection residual")
        for name in UNIT_RANGE_COLUMNS:
            if name in cols:
                v = cols[name]
                out.add_mask(name, (v < 0) | (v > 1), "value outside [0, 1]")
        if "det_box_xyxy" in cols:
            box = cols["det_box_xyxy"]
            out.add_mask("det_box_xyxy", (box[:, 2] < box[:, 0]) | (box[:, 3] < box[:, 1]), "box inverted")
        size = _image_size(cols, meta, out)
        if "landmarks_px" in cols and size is not None:
            lm = cols["landmarks_px"].astype(np.float64)  # (N, K, 2)
            low = -LANDMARK_MARGIN * size[:, None, :]
            high = (1 + LANDMARK_MARGIN) * size[:, None, :]
            far = _rows_any((lm < low) | (lm > high))
            out.add_mask(
                "landmarks_px", far, f"landmarks more than {LANDMARK_MARGIN:.0%} of the image outside it"
            )


def _read_columns(
    pf: Any, schema: FrameSchema, usable: list[str], out: Problems
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None:
    """Numpy views of the usable columns and the null rows of each; None after reporting unreadable data."""
    try:
        table = pf.read(columns=usable)
    except (OSError, pa.ArrowException):
        for name in usable:
            try:
                pf.read(columns=[name])
            except (OSError, pa.ArrowException) as exc:
                out.add(name, f"unreadable column data (corrupt page): {exc}")
        if not out.items:
            out.add(None, "unreadable Parquet data")
        return None
    cols: dict[str, np.ndarray] = {}
    nulls: dict[str, np.ndarray] = {}
    for name in usable:
        spec = schema.column(name)
        column = table.column(name)
        if column.null_count:
            if not spec.may_be_null:
                out.add_mask(name, null_mask(column), "null in a required column")
                continue
            nulls[name] = null_mask(column)
        try:
            cols[name] = to_numpy(spec, column)
        except ShardError as exc:
            out.add(name, exc.reason)
    return cols, nulls


def check_shard(path: Path, out: Problems) -> ShardInfo | None:
    """Run every single-file check on ``path``, adding to ``out``; ShardInfo when the file could be read."""
    try:
        pf = open_parquet(path)
        meta = file_metadata(pf, path)
    except ShardError as exc:
        out.add(None, exc.reason)
        return None
    try:
        schema = schema_of(meta, path)
    except ShardError as exc:
        out.add("metadata.schema_version", exc.reason)
        return None
    _check_metadata(meta, schema, path, out)
    mismatched = set()
    for column, reason in schema.diff(pf.schema_arrow):
        out.add(column, f"schema mismatch: {reason}")
        mismatched.add(column)
    num_rows = pf.metadata.num_rows
    if meta.get("num_frames") != num_rows:
        out.add("metadata.num_frames", f"num_frames {meta.get('num_frames')!r} != {num_rows} rows")
    usable = [n for n in pf.schema_arrow.names if schema.has_column(n) and n not in mismatched]
    read = _read_columns(pf, schema, usable, out)
    if read is None:
        return ShardInfo(num_rows, meta, math.nan)
    cols, nulls = read
    if num_rows == 0:
        out.add(None, "shard has no rows")
    _check_identity(cols, path.stem, out)
    _check_finite(cols, schema, nulls, out)
    # range checks see infinities as NaN: those are reported once, as "infinite value"
    no_inf = {k: np.where(np.isinf(v), np.nan, v) if v.dtype.kind == "f" else v for k, v in cols.items()}
    _check_ranges(no_inf, schema, meta, out)
    ts = cols.get("timestamp_s")
    last = float(ts[-1]) if ts is not None and len(ts) else math.nan
    return ShardInfo(num_rows, meta, last)


def validate_shard(path: Path, max_frames: int = MAX_FRAMES_PER_CHECK) -> list[Problem]:
    """Every problem of one shard file (empty list when valid); files are named by their base name."""
    path = Path(path)
    out = Problems(path.name, max_frames)
    check_shard(path, out)
    return out.items

"""Writer/reader/manifest: atomicity (incl. a killed writer), determinism, typed views, a second reader."""

from __future__ import annotations

import json
import multiprocessing
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest

from hdtf3d.errors import ShardError
from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import (
    ENTRY_KEYS,
    MANIFEST_NAME,
    clip_entry,
    load_manifest,
    manifest_entry,
    update_manifest,
)
from hdtf3d.shards.reader import open_shard_dataset, read_shard
from hdtf3d.shards.schema import load_schema
from hdtf3d.shards.validate import validate_dir, validate_shard
from hdtf3d.shards.writer import ROW_GROUP_ROWS, ShardWriter, atomic_write_bytes, is_temp_name

REPO = Path(__file__).resolve().parents[2]


def _write(path: Path, cols: dict[str, np.ndarray], meta: dict[str, Any], batch: int) -> bytes:
    n = len(cols["frame_index"])
    with ShardWriter(path, meta) as writer:
        for start in range(0, n, batch):
            writer.write_batch({k: v[start : start + batch] for k, v in cols.items()})
    return path.read_bytes()


def test_schema_loaded_from_json() -> None:
    schema = load_schema()
    assert schema.version == 2
    doc = json.loads((REPO / "schemas" / "frame.v2.json").read_text())
    assert schema.names == [c["name"] for c in doc["columns"]]
    assert schema.column("landmarks_px").shape == (478, 2)
    field = schema.arrow_schema.field("landmarks_px")  # nested: 478 rows of (x, y)
    assert field.type.list_size == 478 and field.type.value_type.list_size == 2
    assert json.loads(field.metadata[b"shape"]) == [478, 2] and field.metadata[b"unit"] == b"px"
    assert field.metadata[b"description"].decode() == schema.column("landmarks_px").doc
    assert schema.column("light_sh").shape == (9, 3)
    for spec in schema.columns:  # every column has a unit declared in the schema and a description
        meta = schema.arrow_schema.field(spec.name).metadata
        assert spec.unit in schema.units and meta[b"unit"].decode() == spec.unit and spec.doc
    assert set(schema.required_metadata) <= set(schema.metadata_keys)
    assert {c.name for c in schema.rotation_columns()} >= {"pose_jaw", "cam_rotation", "pose_eye_left"}
    v1 = load_schema(1).arrow_schema.field("landmarks_px")  # version 1 stays readable: flat, shape only
    assert v1.type.list_size == 956 and set(v1.metadata) == {b"shape"}
    with pytest.raises(ShardError, match="unknown schema version 7"):
        load_schema(7)


def test_deterministic_bytes_independent_of_batching(tmp_path: Path, factory: Any) -> None:
    n = ROW_GROUP_ROWS + 44  # two row groups
    cols = factory.clip_columns("clip", n)
    meta = factory.clip_metadata("clip", n, None)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = _write(tmp_path / "a" / "clip.parquet", cols, meta, batch=7)
    second = _write(tmp_path / "b" / "clip.parquet", cols, meta, batch=100)
    assert first == second
    assert pq.ParquetFile(str(tmp_path / "a" / "clip.parquet")).metadata.num_row_groups == 2


def test_reader_views_and_roundtrip(shard_dir: Path, factory: Any, layout_version: int) -> None:
    shard = read_shard(ShardLayout.of(shard_dir).shard("clip_a"))
    cols = factory.clip_columns("clip_a", 40, seed=0, version=layout_version)
    assert shard.num_frames == 40 and shard.metadata["num_frames"] == 40
    assert shard.metadata["schema_version"] == layout_version
    np.testing.assert_array_equal(shard.array("light_sh"), cols["light_sh"].astype(np.float32))
    lm = shard.array("landmarks_px")
    assert lm.shape == (40, 478, 2) and lm.dtype == np.float32
    np.testing.assert_array_equal(lm, cols["landmarks_px"].astype(np.float32))
    assert shard.array("image_size").shape == (40, 2)
    assert shard.array("focal_px").shape == (40,)
    assert shard.array("face_found").dtype == np.bool_
    assert np.isnan(shard.array("expression_coarse")).all()  # optional column omitted -> NaN
    assert list(shard.array("clip_id")) == ["clip_a"] * 40
    dataset = open_shard_dataset(shard_dir)
    assert dataset.count_rows() == 70


def test_duckdb_reads_directory_unchanged(shard_dir: Path, factory: Any) -> None:
    frames = ShardLayout.of(shard_dir).frames_dir
    query = (
        f"SELECT clip_id, frame_index, landmarks_px, image_size FROM read_parquet('{frames}/*.parquet') "
        "ORDER BY clip_id, frame_index"
    )
    relation = duckdb.sql(query)
    assert relation is not None
    rows = relation.fetchall()
    assert len(rows) == 70
    for clip_id, seed, n in (("clip_a", 0, 40), ("clip_b", 1, 30)):
        expected = factory.clip_columns(clip_id, n, seed)["landmarks_px"].astype(np.float32)
        got = np.array([r[2] for r in rows if r[0] == clip_id], dtype=np.float32).reshape(n, 478, 2)
        np.testing.assert_array_equal(got, expected)  # NaN-aware, bit-exact float32
        assert [r[1] for r in rows if r[0] == clip_id] == list(range(n))


def test_exception_inside_writer_leaves_nothing(tmp_path: Path, factory: Any) -> None:
    cols = factory.clip_columns("clip", 20)
    with (
        pytest.raises(RuntimeError),
        ShardWriter(tmp_path / "clip.parquet", factory.clip_metadata("clip", 20, None)) as w,
    ):
        w.write_batch(cols)
        raise RuntimeError("stage failed")
    assert list(tmp_path.iterdir()) == []


def test_killed_writer_leaves_no_complete_file(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from pathlib import Path
        from conftest import clip_columns, clip_metadata
        from hdtf3d.shards.writer import ShardWriter
        n = 600
        cols = clip_columns("clip", n)
        with ShardWriter(Path({str(tmp_path)!r}) / "clip.parquet", clip_metadata("clip", n, None)) as w:
            for start in range(0, 520, 40):  # two full row groups reach the temp file
                w.write_batch({{k: v[start:start + 40] for k, v in cols.items()}})
            os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, timeout=60)
    assert proc.returncode == -9, proc.stderr.decode()
    names = [p.name for p in tmp_path.iterdir()]
    assert not any(name.endswith(".parquet") for name in names), names
    temps = [tmp_path / name for name in names if is_temp_name(name)]
    assert len(temps) == 1 and temps[0].stat().st_size > 0  # batches were streamed, not buffered
    assert any("unreadable Parquet" in p.reason for p in validate_shard(temps[0]))
    report = validate_dir(tmp_path)
    reasons = {(p.file, p.reason) for p in report.problems}
    assert (temps[0].name, "leftover temp file of an interrupted write") in reasons
    assert not report.ok


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda c, m: c.pop("expression"), "missing required columns"),
        (lambda c, m: c.update(bogus=np.zeros(20)), "not in schema"),
        (lambda c, m: c.update(landmarks_px=np.zeros((20, 468, 2))), "shape"),
        (lambda c, m: c.update(frame_index=np.arange(20.0)), "cannot be stored as int32"),
        (lambda c, m: c.update(face_found=np.ones(20, int)), "expected bool"),
        (lambda c, m: c.update(det_score=np.zeros(19)), "different lengths"),
        (lambda c, m: m.update(num_frames=21), "num_frames 21 != 20"),
    ],
)
def test_writer_rejects_bad_input(tmp_path: Path, factory: Any, change: Any, match: str) -> None:
    cols = factory.clip_columns("clip", 20)
    meta = factory.clip_metadata("clip", 20, None)
    change(cols, meta)
    with pytest.raises(ShardError, match=match), ShardWriter(tmp_path / "clip.parquet", meta) as w:
        w.write_batch(cols)
    assert list(tmp_path.iterdir()) == []


def test_writer_checks_metadata(tmp_path: Path, factory: Any) -> None:
    meta = factory.clip_metadata("clip", 20, None)
    with pytest.raises(ShardError, match="clip_id 'clip' != file stem"):
        ShardWriter(tmp_path / "other.parquet", meta)
    with pytest.raises(ShardError, match=r"missing required keys \['identity'\]"):
        ShardWriter(tmp_path / "clip.parquet", {k: v for k, v in meta.items() if k != "identity"})
    with pytest.raises(ShardError, match="not strict JSON"):
        ShardWriter(tmp_path / "clip.parquet", {**meta, "fps": float("nan")})
    with pytest.raises(ShardError, match="no frames written"), ShardWriter(tmp_path / "clip.parquet", meta):
        pass
    with ShardWriter(tmp_path / "clip.parquet", meta) as w:
        w.write_batch(factory.clip_columns("clip", 20))
        w.update_metadata({"identity": {"shape": [1.0] * 100}})
    assert read_shard(tmp_path / "clip.parquet").metadata["identity"]["shape"][0] == 1.0


def test_empty_columns_is_schema_complete(tmp_path: Path, factory: Any) -> None:
    schema = load_schema()
    cols: dict[str, Any] = empty_columns(12, schema)
    assert set(cols) == {c.name for c in schema.columns if not c.optional}
    assert cols["landmarks_px"].shape == (12, 478, 2) and np.isnan(cols["landmarks_px"]).all()
    assert "expression_coarse" in empty_columns(3, schema, include_optional=True)
    cols["clip_id"] = ["clip"] * 12
    cols["timestamp_s"] = np.arange(12) / factory.FPS
    cols["image_size"][:] = (factory.WIDTH, factory.HEIGHT)
    with ShardWriter(tmp_path / "clip.parquet", factory.clip_metadata("clip", 12, None)) as w:
        w.write_batch(cols)
    assert validate_shard(tmp_path / "clip.parquet") == []  # all-NaN frames with no face are valid


def test_atomic_write_bytes(tmp_path: Path) -> None:
    target = tmp_path / "x.json"
    atomic_write_bytes(target, b"one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two" and [p.name for p in tmp_path.iterdir()] == ["x.json"]
    with pytest.raises(ShardError, match="cannot write"):
        atomic_write_bytes(tmp_path / "missing" / "x.json", b"")


def test_manifest_update_keeps_unknown_keys_and_removes(v2_dir: Path, v1_dir: Path) -> None:
    shard_dir = v2_dir
    path = shard_dir / MANIFEST_NAME
    doc = json.loads(path.read_text())
    doc["split"] = {"seed": 0, "test_speakers": ["RD_Radio34"]}
    path.write_text(json.dumps(doc))
    entry = manifest_entry(shard_dir / "frames" / "clip_b.parquet", None, "train")
    assert entry["parquet"] == "frames/clip_b.parquet" and entry["wav"] is None
    assert entry["demo_assets"] is True and entry["assets"] == {"face_model": "1" * 64}
    assert (entry["width"], entry["height"], entry["config_hash"]) == (512, 384, "abc123")
    assert entry["source"] == {"path": "/videos/clip_b.mp4", "sha256": "0" * 64}
    assert entry["track"] == {"residual_median_px": None, "residual_p95_px": None, "face_ratio": None}
    assert (
        entry["rows"] == 30 and entry["duration_s"] == pytest.approx(30 / 25) and entry["wav_sha256"] is None
    )
    update_manifest(shard_dir, {"clip_b": entry})
    doc = load_manifest(shard_dir)
    assert (
        doc["split"]["seed"] == 0 and doc["clips"]["clip_b"]["split"] == "train" and "clip_a" in doc["clips"]
    )
    update_manifest(shard_dir, {"clip_a": None})
    assert set(load_manifest(shard_dir)["clips"]) == {"clip_b"}
    with pytest.raises(ShardError, match="bad split"):
        manifest_entry(shard_dir / "frames" / "clip_b.parquet", None, "val")
    with pytest.raises(ShardError, match="no manifest"):
        load_manifest(shard_dir.parent)
    assert load_manifest(v1_dir)["schema_version"] == 1  # read, but never updated in place
    with pytest.raises(ShardError, match="version-1 manifest is read only"):
        update_manifest(v1_dir, {"clip_a": None})
    with pytest.raises(ShardError, match="read only"):
        manifest_entry(v1_dir / "clip_a.parquet", None, "train")


def test_manifest_entry_track_summary_from_footer(v2_dir: Path, factory: Any) -> None:
    shard = v2_dir / "frames" / "clip_a.parquet"
    stats = {"residual_median_px": 1.25, "residual_p95_px": float("nan"), "face_found_ratio": 0.95}
    meta = {**read_shard(shard).metadata, "stats": {**stats, "residual_p95_px": None}}
    entry = clip_entry(meta, rows=40, last_timestamp_s=1.56, parquet="frames/clip_a.parquet",
                       parquet_sha256="x", wav=None, wav_sha256=None, split="test")  # fmt: skip
    assert entry["track"] == {"residual_median_px": 1.25, "residual_p95_px": None, "face_ratio": 0.95}
    assert entry["duration_s"] == pytest.approx(1.6) and entry["speaker"] == "clip_a"
    with pytest.raises(ShardError, match="fps"):
        clip_entry({**meta, "fps": 0}, rows=40, last_timestamp_s=1.0, parquet="p", parquet_sha256="x",
                   wav=None, wav_sha256=None, split=None)  # fmt: skip


def _update_many(directory: str, worker: int) -> None:
    entry: dict[str, Any] = dict.fromkeys(ENTRY_KEYS)
    entry.update(rows=1, duration_s=0.04, fps=25.0, parquet_sha256="0")
    for i in range(10):
        update_manifest(Path(directory), {f"w{worker}_{i}": entry})


def test_concurrent_manifest_updates_lose_nothing(tmp_path: Path) -> None:
    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=_update_many, args=(str(tmp_path), w)) for w in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(30)
    assert all(p.exitcode == 0 for p in procs)
    assert len(load_manifest(tmp_path)["clips"]) == 40

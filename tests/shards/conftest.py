"""Builders for synthetic, schema-conforming shard directories (plausible values, stdlib-wave audio)."""

from __future__ import annotations

import json
import wave
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.manifest import manifest_entry, update_manifest
from hdtf3d.shards.schema import load_schema
from hdtf3d.shards.writer import ShardWriter

FPS = 25.0
WIDTH, HEIGHT = 512, 384
SAMPLE_RATE = 16000
CLIPS = {"clip_a": (40, True, "train"), "clip_b": (30, False, "test")}  # frames, has audio, split


def clip_columns(clip_id: str, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Plausible per-frame values for ``n`` frames: a face everywhere except one interpolated frame
    (index 5) and one frame with no face and no fill (index 7)."""
    rng = np.random.default_rng(seed)
    schema = load_schema()
    cols = empty_columns(n, schema)
    cols["clip_id"] = np.array([clip_id] * n, dtype=object)
    cols["timestamp_s"] = np.arange(n) / FPS
    found = np.ones(n, bool)
    found[[5, 7]] = False
    interp = np.zeros(n, bool)
    interp[5] = True
    cols["face_found"], cols["interpolated"], cols["fit_ok"] = found, interp, found.copy()
    cols["num_faces"] = np.where(found, 1, 0).astype(np.int16)
    cols["low_confidence"] = np.zeros(n, bool)
    cols["image_size"] = np.tile(np.array([WIDTH, HEIGHT], np.int32), (n, 1))
    center = np.array([WIDTH / 2, HEIGHT / 2]) + rng.normal(0, 5, (n, 1, 2))
    landmarks = center + rng.normal(0, 60, (n, schema.sizes["landmarks"], 2))
    box = np.concatenate([landmarks.min(1), landmarks.max(1)], axis=1)
    defined = found | interp  # smoothed parameters exist on interpolated frames too

    def put(name: str, values: np.ndarray, where: np.ndarray) -> None:
        cols[name][where] = values[where]

    put("landmarks_px", landmarks, found)
    put("det_box_xyxy", box, found)
    put("det_score", rng.uniform(0.6, 1.0, n), found)
    put("landmark_confidence", rng.uniform(0.5, 1.0, n), found)
    for name in ("shape", "albedo", "light_sh", "pose_global"):
        put(name, rng.normal(0, 0.3, cols[name].shape), found)
    put("cam_weak", np.tile([8.0, 0.01, 0.02], (n, 1)), found)
    for name in ("expression", "pose_neck", "pose_jaw", "pose_eye_left", "pose_eye_right"):
        put(name, rng.normal(0, 0.2, cols[name].shape), defined)
    fitted = found | interp
    put("cam_rotation", rng.normal(0, 0.2, (n, 3)), fitted)
    put("cam_translation", np.column_stack([rng.normal(0, 0.01, (n, 2)), np.full(n, 0.6)]), fitted)
    put("focal_px", np.full(n, 700.0), fitted)
    put("principal_point_px", np.tile([WIDTH / 2, HEIGHT / 2], (n, 1)), fitted)
    put("cam_weak_full", np.tile([1100.0, WIDTH / 2, HEIGHT / 2], (n, 1)), fitted)
    put("reprojection_px", rng.uniform(0.5, 2.0, n), found)
    return cols


def clip_metadata(clip_id: str, n: int, audio_samples: int | None) -> dict[str, Any]:
    """Every required metadata key (schema_version/num_frames are filled by the writer)."""
    return {
        "clip_id": clip_id,
        "hdtf3d_version": "0.1.0",
        "source": {"path": f"/videos/{clip_id}.mp4", "sha256": "0" * 64},
        "fps": FPS,
        "width": WIDTH,
        "height": HEIGHT,
        "assets": {"face_model": {"sha256": "1" * 64, "demo": True}},
        "demo_assets": True,
        "config_hash": "abc123",
        "identity": {"shape": [0.0] * 100},
        "audio": {
            "present": audio_samples is not None,
            "file": f"{clip_id}.wav" if audio_samples is not None else None,
            "sample_rate": SAMPLE_RATE if audio_samples is not None else None,
            "num_samples": audio_samples or 0,
        },
    }


def write_wav(path: Path, seconds: float, seed: int = 0) -> int:
    """16-bit PCM mono 16 kHz noise of ``seconds``; returns the sample count."""
    samples = int(round(seconds * SAMPLE_RATE))
    pcm = (np.random.default_rng(seed).normal(0, 3000, samples)).astype("<i2")
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(SAMPLE_RATE)
        w.writeframes(pcm.tobytes())
    return samples


def write_clip(directory: Path, clip_id: str, n: int, audio: bool, split: str | None, seed: int = 0) -> None:
    """Shard (+ wav) of one clip and its manifest entry."""
    wav = directory / f"{clip_id}.wav"
    samples = write_wav(wav, n / FPS, seed) if audio else None
    cols = clip_columns(clip_id, n, seed)
    with ShardWriter(directory / f"{clip_id}.parquet", clip_metadata(clip_id, n, samples)) as writer:
        for start in range(0, n, 16):
            writer.write_batch({k: v[start : start + 16] for k, v in cols.items()})
    entry = manifest_entry(directory / f"{clip_id}.parquet", wav if audio else None, split)
    update_manifest(directory, {clip_id: entry})


class Factory:
    """The builders above, handed to tests as the ``factory`` fixture (conftest is not importable)."""

    FPS = FPS
    WIDTH = WIDTH
    HEIGHT = HEIGHT
    clip_columns = staticmethod(clip_columns)
    clip_metadata = staticmethod(clip_metadata)
    write_wav = staticmethod(write_wav)
    write_clip = staticmethod(write_clip)
    rewrite_table = staticmethod(lambda *a, **k: rewrite_table(*a, **k))
    replace_column = staticmethod(lambda *a, **k: replace_column(*a, **k))


@pytest.fixture
def factory() -> type[Factory]:
    return Factory


@pytest.fixture
def shard_dir(tmp_path: Path) -> Path:
    """A valid directory with two clips (clip_a with audio, clip_b without)."""
    directory = tmp_path / "shards"
    directory.mkdir()
    for seed, (clip_id, (n, audio, split)) in enumerate(CLIPS.items()):
        write_clip(directory, clip_id, n, audio, split, seed)
    return directory


def rewrite_table(
    path: Path, edit: Callable[[pa.Table], pa.Table], meta_edit: Callable[[dict], dict] | None = None
) -> None:
    """Rewrite a shard in place through ``edit`` (and its hdtf3d metadata through ``meta_edit``),
    bypassing the writer's checks, as a damaged or foreign producer would."""
    pf = pq.ParquetFile(str(path))
    kv = dict(pf.metadata.metadata)
    meta = json.loads(kv[b"hdtf3d"])
    if meta_edit is not None:
        meta = meta_edit(meta)
    table = edit(pf.read())
    schema_meta = {k: v for k, v in kv.items() if k != b"ARROW:schema"}
    schema_meta[b"hdtf3d"] = json.dumps(meta).encode()
    pq.write_table(table.replace_schema_metadata(schema_meta), str(path))


def replace_column(table: pa.Table, name: str, values: np.ndarray) -> pa.Table:
    """``table`` with column ``name`` replaced by numpy ``values (N, *shape)`` of the same Arrow type."""
    field = table.schema.field(name)
    if pa.types.is_fixed_size_list(field.type):
        flat = pa.array(values.reshape(len(values), -1).reshape(-1), type=field.type.value_type)
        arr: pa.Array = pa.FixedSizeListArray.from_arrays(flat, field.type.list_size)
    else:
        arr = pa.array(values, type=field.type)
    return table.set_column(table.schema.get_field_index(name), field, arr)

"""Builders for synthetic, schema-conforming dataset folders (plausible values, stdlib-wave audio).

``shard_dir`` is parametrised over the layouts: v2 (``frames/``, ``audio/``, card) and v1 (flat, the old
schema and manifest), so every validation test runs on both."""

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

from hdtf3d.checksums import sha256_file
from hdtf3d.shards.card import write_card
from hdtf3d.shards.columns import empty_columns, leaf_values
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import (
    ENTRY_KEYS_V1,
    dump_manifest,
    load_manifest,
    manifest_entry,
    update_manifest,
)
from hdtf3d.shards.schema import load_schema
from hdtf3d.shards.writer import ShardWriter

FPS = 25.0
WIDTH, HEIGHT = 512, 384
SAMPLE_RATE = 16000
CLIPS = {"clip_a": (40, True, "train"), "clip_b": (30, False, "test")}  # frames, has audio, split


def clip_columns(clip_id: str, n: int, seed: int = 0, version: int = 2) -> dict[str, np.ndarray]:
    """Plausible per-frame values for ``n`` frames of schema ``version``: a face everywhere except one
    interpolated frame (index 5) and one frame with no face and no fill (index 7)."""
    rng = np.random.default_rng(seed)
    schema = load_schema(version)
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


def write_clip(
    directory: Path,
    clip_id: str,
    n: int,
    audio: bool,
    split: str | None,
    seed: int = 0,
    version: int = 2,
    metadata: dict[str, Any] | None = None,
) -> None:
    """Shard (+ wav) of one clip and its manifest entry, in a folder of layout ``version`` (v2: the card
    is rewritten too; v1: schema v1 and a version-1 manifest, as hdtf3d 0.1 wrote them). ``metadata``
    replaces :func:`clip_metadata` (its ``audio`` block is filled in here)."""
    layout = ShardLayout(directory, version)
    for folder in (layout.frames_dir, layout.audio_dir):
        folder.mkdir(parents=True, exist_ok=True)
    shard, wav = layout.shard(clip_id), layout.wav(clip_id)
    samples = write_wav(wav, n / FPS, seed) if audio else None
    cols = clip_columns(clip_id, n, seed, version)
    meta = clip_metadata(clip_id, n, samples)
    if metadata is not None:
        meta = {**metadata, "audio": meta["audio"]}
    with ShardWriter(shard, meta, load_schema(version)) as writer:
        for start in range(0, n, 16):
            writer.write_batch({k: v[start : start + 16] for k, v in cols.items()})
    if version == 1:
        write_v1_entry(directory, clip_id, shard, wav if audio else None, split)
        return
    update_manifest(directory, {clip_id: manifest_entry(shard, wav if audio else None, split)})
    write_card(directory)


def write_v1_entry(directory: Path, clip_id: str, shard: Path, wav: Path | None, split: str | None) -> None:
    """The version-1 manifest entry of a flat-folder clip (as hdtf3d 0.1 wrote it)."""
    doc = load_manifest(directory, missing_ok=True)
    doc["schema_version"] = 1
    pf = pq.ParquetFile(str(shard))
    last = pf.read_row_group(pf.num_row_groups - 1, columns=["timestamp_s"]).column(0)[-1].as_py()
    entry = {
        "rows": pf.metadata.num_rows,
        "duration_s": round(last + 1.0 / FPS, 6),
        "fps": FPS,
        "parquet_sha256": sha256_file(shard),
        "wav_sha256": sha256_file(wav) if wav is not None else None,
        "split": split,
        "speaker": clip_id,
    }
    assert set(ENTRY_KEYS_V1) <= set(entry)
    doc["clips"][clip_id] = entry
    (directory / "_manifest.json").write_bytes(dump_manifest(doc))


class Factory:
    """The builders above, handed to tests as the ``factory`` fixture (conftest is not importable)."""

    FPS = FPS
    WIDTH = WIDTH
    HEIGHT = HEIGHT
    clip_columns = staticmethod(clip_columns)
    clip_metadata = staticmethod(clip_metadata)
    write_wav = staticmethod(write_wav)
    write_clip = staticmethod(write_clip)
    make_dir = staticmethod(lambda *a, **k: make_dir(*a, **k))
    rewrite_table = staticmethod(lambda *a, **k: rewrite_table(*a, **k))
    replace_column = staticmethod(lambda *a, **k: replace_column(*a, **k))
    flat_values = staticmethod(lambda *a, **k: flat_values(*a, **k))


@pytest.fixture
def factory() -> type[Factory]:
    return Factory


@pytest.fixture(params=[2, 1], ids=["v2", "v1"])
def layout_version(request: pytest.FixtureRequest) -> int:
    """The dataset-folder layout (and schema) version of ``shard_dir``."""
    return int(request.param)


def make_dir(directory: Path, version: int = 2) -> Path:
    """A valid folder with two clips (clip_a with audio, clip_b without) of layout ``version``."""
    directory.mkdir(parents=True)
    for seed, (clip_id, (n, audio, split)) in enumerate(CLIPS.items()):
        write_clip(directory, clip_id, n, audio, split, seed, version)
    return directory


@pytest.fixture
def shard_dir(tmp_path: Path, layout_version: int) -> Path:
    """A valid dataset folder with two clips (clip_a with audio, clip_b without), layout v2 and v1."""
    return make_dir(tmp_path / "shards", layout_version)


@pytest.fixture
def v2_dir(tmp_path: Path) -> Path:
    """A valid version-2 dataset folder (two clips)."""
    return make_dir(tmp_path / "shards_v2", 2)


@pytest.fixture
def v1_dir(tmp_path: Path) -> Path:
    """A valid version-1 (flat) dataset folder as hdtf3d 0.1 wrote it (two clips)."""
    return make_dir(tmp_path / "shards_v1", 1)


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
    """``table`` with column ``name`` replaced by numpy ``values (N, ...)``, same (nested) Arrow type."""
    field = table.schema.field(name)
    sizes, leaf = [], field.type
    while pa.types.is_fixed_size_list(leaf):
        sizes.append(leaf.list_size)
        leaf = leaf.value_type
    arr: pa.Array = pa.array(np.asarray(values).reshape(-1) if sizes else values, type=leaf)
    for size in reversed(sizes):
        arr = pa.FixedSizeListArray.from_arrays(arr, size)
    return table.set_column(table.schema.get_field_index(name), field, arr)


def flat_values(table: pa.Table, name: str) -> np.ndarray:
    """Column ``name`` as numpy ``(N, prod(shape))`` (scalars: ``(N,)``), whatever the nesting."""
    column = table.column(name).combine_chunks()
    if not pa.types.is_fixed_size_list(column.type):
        return column.to_numpy(zero_copy_only=False).copy()
    leaf = leaf_values(column)
    return leaf.to_numpy(zero_copy_only=False).copy().reshape(len(table), -1)

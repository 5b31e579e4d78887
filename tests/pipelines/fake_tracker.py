"""A light stand-in for ``pipelines.track`` used by the orchestration tests (``RunOptions.track_module``).

The "video" is a text file of commands: ``ok N`` writes a valid N-frame shard (no face anywhere, NaN
parameters, a 16 kHz wav), ``media`` raises MediaError, ``noface`` raises NoFaceError, ``crash`` kills the
worker process (SIGKILL), ``segv`` segfaults it (SIGSEGV), ``crash-once MARKER`` kills it only while the file
MARKER does not exist (creating it first: the retry succeeds), ``sleep S`` waits first, ``started DIR``
first creates ``DIR/<clip_id>``. The config is a dict; its ``tag`` feeds the config hash.
Every shard's bytes are a pure function of (clip id, commands, config), like the real tracker's.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d import stage_timer
from hdtf3d.errors import MediaError, NoFaceError
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import manifest_entry
from hdtf3d.shards.schema import load_schema
from hdtf3d.shards.writer import ShardWriter, atomic_write_bytes
from pipelines.dataset_plan import ClipSpec

FPS = 25.0


@dataclass(frozen=True)
class TrackResult:
    clip_id: str
    shard_path: Path
    wav_path: Path | None
    num_frames: int
    duration_s: float
    truncated: str | None = None


def precision_plan(config: dict[str, Any], assets: Any) -> None:
    return None  # no encoders


def config_hash(config: dict[str, Any], assets: Any, plan: None = None) -> str:
    return hashlib.sha256(repr(sorted(config.items())).encode()).hexdigest()[:16]


def _columns(n: int, clip_id: str) -> dict[str, Any]:
    schema = load_schema()
    cols: dict[str, Any] = {}
    for col in schema.columns:
        if col.optional:
            continue
        shape = (n, *col.shape)
        if col.name == "clip_id":
            cols[col.name] = [clip_id] * n
        elif col.name == "frame_index":
            cols[col.name] = np.arange(n, dtype=np.int32)
        elif col.name == "timestamp_s":
            cols[col.name] = np.arange(n, dtype=np.float64) / FPS
        elif col.name == "image_size":
            cols[col.name] = np.tile(np.array([64, 48], dtype=np.int32), (n, 1))
        elif col.dtype == "bool":
            cols[col.name] = np.zeros(shape, dtype=bool)
        elif col.dtype.startswith("float"):
            cols[col.name] = np.full(shape, np.nan, dtype=col.dtype)
        else:
            cols[col.name] = np.zeros(shape, dtype=col.dtype)
    return cols


def _wav(n: int) -> bytes:
    import io
    import wave

    samples = int(round(n / FPS * 16000))
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes((np.arange(samples) % 100).astype("<i2").tobytes())
    return buf.getvalue()


def track_clip(spec: ClipSpec, out_dir: Path, config: dict[str, Any], assets: Any,
               on_published: Callable[[str, dict[str, Any]], None] | None = None,
               plan: None = None) -> TrackResult:
    words = Path(spec.video).read_text().split()
    if not words:
        raise MediaError(spec.video, "empty file")
    while words and words[0] in ("sleep", "started"):
        if words[0] == "sleep":
            time.sleep(float(words[1]))
        else:
            (Path(words[1]) / spec.clip_id).write_text(str(os.getpid()))
        words = words[2:]
    if words[0] == "media":
        raise MediaError(spec.video, "cannot decode: invalid data")
    if words[0] == "noface":
        raise NoFaceError(spec.video, "no face tracked in any of 10 frames")
    if words[0] == "crash":
        os.kill(os.getpid(), signal.SIGKILL)
    if words[0] == "segv":
        stage_timer.enter("decode")  # as the real tracker's StageTimer does
        ctypes.string_at(0)
    if words[0] == "crash-once":
        marker = Path(words[1])
        if not marker.exists():
            marker.write_text("crashed once")
            os.kill(os.getpid(), signal.SIGKILL)
        words = words[2:]
    n = int(words[1])
    layout = ShardLayout.for_writing(out_dir)
    wav_path = layout.wav(spec.clip_id)
    meta = {
        "hdtf3d_version": "test", "clip_id": spec.clip_id,
        "source": {"path": spec.video.name, "start_s": spec.start_s, "end_s": spec.end_s, **spec.extra},
        "fps": FPS, "width": 64, "height": 48, "assets": {}, "demo_assets": True,
        "config_hash": config_hash(config, assets), "identity": {},
        "audio": {"present": True, "file": wav_path.name, "sample_rate": 16000},
    }
    atomic_write_bytes(wav_path, _wav(n))
    shard_path = layout.shard(spec.clip_id)
    with ShardWriter(shard_path, meta) as writer:
        writer.write_batch(_columns(n, spec.clip_id))
    if on_published is not None:  # as publish_clip hands the real tracker's caller the clip's entry
        on_published(spec.clip_id, manifest_entry(shard_path, wav_path, None))
    return TrackResult(spec.clip_id, shard_path, wav_path, n, n / FPS)

"""`hdtf3d export`: a dataset folder -> the files an audio-driven trainer reads (layouts in
:mod:`hdtf3d.export.layouts`), at a chosen fps, audio kept in sync.

Per clip: the shard's parameters (identity shape from the metadata, as ``render`` poses them) and its
wav. Unusable frames — rows without finite expression, jaw and camera (a gap longer than the tracker's
smoother fills; see the schema's ``conventions.missing``) — have no place in the target layouts, which
know no missing frame: the clip is **split** there into parts ``<subject>_01``, ``_02``, ... and a
part shorter than ``min_seconds`` is left out (listed in ``export.json``). Frames the smoother filled
(``interpolated`` in the shard) are finite and kept; they stay **marked**: the ``interpolated`` mask
of ``flame-npz`` and the per-sequence count in ``export.json``.

Each part is resampled to the target fps (:mod:`hdtf3d.export.resample`: Slerp for rotations) and its
wav cut to exactly ``frames / fps`` seconds from the part's first timestamp (16-bit PCM samples copied,
zero-padded only past the end of the shard's wav), so frame ``k`` is audio ``[k / fps, (k+1) / fps)``.

Names: a clip's subject is its id with ``_`` written ``-`` (``RD_Radio34_0`` -> ``RD-Radio34-0``), a
sequence ``<subject>_<part>``: the trainers' loaders find the subject as the name without its last
``_`` field (FaceFormer, CodeTalker) or as its first ``_`` field (other FaceFormer versions), and the
sentence number in its last two characters. Two clips whose ids map to the same subject: the second
is not exported (listed under ``failed``).

Files (``OUT``): ``wav/<seq>.wav``; ``vertices``: ``vertices_npy/<seq>.npy``, ``templates.pkl`` (and
``templates/<subject>.npy``), ``subjects_<split>.txt`` (space-separated, for the trainers'
``--train_subjects``-style options); ``flame-npz``: ``flame/<seq>.npz``; both: ``export.json`` (every
sequence: clip, subject, speaker, split, source rows, start, frames, interpolated frames).
"""

from __future__ import annotations

import io
import json
import os
import pickle
import wave
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.assets.registry import AssetSet
from hdtf3d.errors import HDTF3DError, ShardError
from hdtf3d.export.layouts import LAYOUTS, VERTEX_LAYOUT, flame_arrays, neutral_template, sequence_vertices
from hdtf3d.export.resample import Resampler, frame_count, usable_runs
from hdtf3d.face_model.flame import FaceModel
from hdtf3d.face_model.loaded import load_face_assets
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import load_manifest
from hdtf3d.shards.reader import Shard, read_shard
from hdtf3d.viz.geometry import FrameParams, finite_frames
from pipelines.render import _check_face_model, _shard_params

ROTATIONS = ("pose_jaw", "pose_neck", "pose_eye_left", "pose_eye_right", "cam_rotation")
LINEAR = ("expression", "cam_translation", "focal_px", "principal_point_px")
FLAGS_ANY, FLAGS_ALL = ("interpolated", "low_confidence"), ("face_found", "fit_ok")


@dataclass(frozen=True)
class ExportConfig:
    """layout: one of LAYOUTS; fps: target frame rate; min_seconds: shortest part kept."""

    layout: str = VERTEX_LAYOUT
    fps: float = 25.0
    min_seconds: float = 1.0

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout {self.layout!r} not one of {LAYOUTS}")


@dataclass(frozen=True)
class Part:
    """One exported sequence: rows ``[start, stop)`` of a clip resampled to ``times_s`` (M,)."""

    name: str
    start: int
    stop: int
    times_s: np.ndarray
    params: FrameParams
    flags: dict[str, np.ndarray]


def _resampled(params: FrameParams, flags: dict[str, np.ndarray], rows: slice, times: np.ndarray,
               out_times: np.ndarray) -> tuple[FrameParams, dict[str, np.ndarray]]:
    rs = Resampler.between(times[rows], out_times)
    cols: dict[str, np.ndarray] = {}
    for name in ROTATIONS:  # unmeasured neck/eyes are posed as 0 (viz.geometry): exported as 0 too
        cols[name] = rs.rotations(np.nan_to_num(getattr(params, name)[rows]))
    for name in LINEAR:
        cols[name] = rs.linear(getattr(params, name)[rows])
    new_flags = {k: rs.any_of(flags[k][rows]) for k in FLAGS_ANY}
    new_flags.update({k: rs.all_of(flags[k][rows]) for k in FLAGS_ALL})
    return FrameParams(shape=params.shape, **cols), new_flags


def subject_of(clip_id: str) -> str:
    """The trainers' subject name of a clip: its id without ``_`` (see the module doc)."""
    return clip_id.replace("_", "-")


def clip_parts(shard: Shard, params: FrameParams, config: ExportConfig) -> tuple[list[Part], list[dict]]:
    """The parts of one clip (split at unusable rows, resampled) and the runs left out as too short."""
    times = shard.array("timestamp_s").astype(np.float64)
    src_fps = float(shard.metadata["fps"])
    flags = {k: shard.array(k).astype(bool) for k in (*FLAGS_ANY, *FLAGS_ALL)}
    parts: list[Part] = []
    dropped: list[dict] = []
    for a, b in usable_runs(finite_frames(params) & np.isfinite(times)):
        duration = float(times[b - 1] + 1.0 / src_fps - times[a])
        if duration < config.min_seconds:
            dropped.append({"clip_id": shard.clip_id, "rows": [a, b], "duration_s": round(duration, 4)})
            continue
        out_times = times[a] + np.arange(frame_count(duration, config.fps)) / config.fps
        p, f = _resampled(params, flags, slice(a, b), times, out_times)
        parts.append(Part(f"{subject_of(shard.clip_id)}_{len(parts) + 1:02d}", a, b, out_times, p, f))
    return parts, dropped


def cut_wav(wav_path: Path, start_s: float, frames: int, fps: float) -> tuple[bytes, int, int]:
    """(wav bytes, samples, padded samples): ``[start_s, start_s + frames / fps)`` of a PCM16 mono wav."""
    with wave.open(str(wav_path), "rb") as w:
        rate, width, channels = w.getframerate(), w.getsampwidth(), w.getnchannels()
        pcm = w.readframes(w.getnframes())
    if width != 2 or channels != 1:
        raise ShardError(wav_path, f"expected 16-bit mono PCM, got {8 * width}-bit x {channels}")
    samples = np.frombuffer(pcm, "<i2")
    first, count = int(round(start_s * rate)), int(round(frames / fps * rate))
    piece = samples[first:first + count]
    padded = count - piece.size
    if padded:
        piece = np.concatenate([piece, np.zeros(padded, "<i2")])
    buf = io.BytesIO()
    with wave.open(buf, "wb") as out:
        out.setnchannels(1)
        out.setsampwidth(2)
        out.setframerate(rate)
        out.writeframes(piece.tobytes())
    return buf.getvalue(), count, padded


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _npz(arrays: dict[str, np.ndarray]) -> bytes:
    """What ``np.savez`` writes (``np.load`` reads it), with fixed zip entry times: the same arrays give
    the same bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            zf.writestr(info, _npy(np.asarray(arrays[name])))
    return buf.getvalue()


class _Models:
    """The face model once per (shape, expression) size."""

    def __init__(self, assets: AssetSet) -> None:
        self.face = load_face_assets(assets.path("face_model"), assets.path("mediapipe_embedding"))
        self.cache: dict[tuple[int, int], FaceModel] = {}

    def get(self, n_shape: int, n_expr: int) -> FaceModel:
        if (n_shape, n_expr) not in self.cache:
            self.cache[(n_shape, n_expr)] = self.face.model(n_shape, n_expr)
        return self.cache[(n_shape, n_expr)]


def _export_clip(shard: Shard, layout: ShardLayout, out: Path, models: _Models, config: ExportConfig,
                 templates: dict[str, np.ndarray]) -> tuple[list[dict], list[dict]]:
    """Write one clip's parts; (sequence rows for export.json, dropped runs)."""
    wav = layout.wav(shard.clip_id)
    if not shard.metadata.get("audio", {}).get("present", False) or not wav.is_file():
        raise ShardError(shard.path, "has no audio (the trainers' layouts need a wav per sequence)")
    shape = (shard.metadata.get("identity") or {}).get("shape")
    if not isinstance(shape, list) or not shape:
        raise ShardError(shard.path, "has no identity shape in its metadata (nothing was fitted)")
    params = _shard_params(shard, np.asarray(shape, np.float64))
    model = models.get(params.shape.size, params.expression.shape[1])
    parts, dropped = clip_parts(shard, params, config)
    rows = []
    for part in parts:
        wav_bytes, samples, padded = cut_wav(wav, float(part.times_s[0]), part.times_s.size, config.fps)
        _write(out / "wav" / f"{part.name}.wav", wav_bytes)
        if config.layout == VERTEX_LAYOUT:
            _write(out / "vertices_npy" / f"{part.name}.npy", _npy(sequence_vertices(model, part.params)))
            templates[subject_of(shard.clip_id)] = neutral_template(model, params.shape)
        else:
            size = np.array([shard.metadata["width"], shard.metadata["height"]])
            arrays = flame_arrays(part.params, part.flags, config.fps, part.times_s, size)
            _write(out / "flame" / f"{part.name}.npz", _npz(arrays))
        rows.append({"sequence": part.name, "clip_id": shard.clip_id, "subject": subject_of(shard.clip_id),
                     "rows": [part.start, part.stop], "start_s": round(float(part.times_s[0]), 6),
                     "frames": int(part.times_s.size), "wav_samples": samples, "wav_padded_samples": padded,
                     "interpolated_frames": int(part.flags["interpolated"].sum())})  # fmt: skip
    return rows, dropped


def export_dataset(directory: Path, out: Path, assets: AssetSet, config: ExportConfig) -> dict[str, Any]:
    """Export every clip of a dataset folder; returns (and writes as ``export.json``) the summary."""
    layout = ShardLayout.of(directory)
    shards = layout.shards()
    if not shards:
        raise HDTF3DError(directory, "no shards to export (a dataset folder made by track/dataset?)")
    clips = load_manifest(directory, missing_ok=True).get("clips", {})
    models = _Models(assets)
    templates: dict[str, np.ndarray] = {}
    sequences: list[dict] = []
    dropped: list[dict] = []
    failed: list[dict] = []
    owners: dict[str, str] = {}
    for path in shards:
        try:
            shard = read_shard(path)
            owner = owners.setdefault(subject_of(shard.clip_id), shard.clip_id)
            if owner != shard.clip_id:
                raise ShardError(path, f"subject name {subject_of(shard.clip_id)} is taken by clip {owner}")
            _check_face_model(shard, assets)
            rows, short = _export_clip(shard, layout, out, models, config, templates)
        except HDTF3DError as exc:
            failed.append({"clip_id": path.stem, "error": str(exc)})
            continue
        entry = clips.get(shard.clip_id, {})
        for row in rows:
            row.update(speaker=entry.get("speaker"), split=entry.get("split"))
        sequences.extend(rows)
        dropped.extend(short)
    if config.layout == VERTEX_LAYOUT:
        _write(out / "templates.pkl", pickle.dumps(dict(sorted(templates.items())), protocol=4))
        for subject, verts in templates.items():
            _write(out / "templates" / f"{subject}.npy", _npy(verts))
        for split in sorted({str(s["split"]) for s in sequences}):
            subjects = sorted({s["subject"] for s in sequences if str(s["split"]) == split})
            _write(out / f"subjects_{split}.txt", (" ".join(subjects) + "\n").encode())
    summary = {"layout": config.layout, "fps": config.fps, "min_seconds": config.min_seconds,
               "source": str(directory), "clips": len(shards), "sequences": sequences,
               "dropped_short_parts": dropped, "failed": failed,
               "frames": sum(s["frames"] for s in sequences)}  # fmt: skip
    _write(out / "export.json", (json.dumps(summary, indent=2, sort_keys=True) + "\n").encode())
    return summary

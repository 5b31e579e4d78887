"""Inference (paper §3.4): audio + style + reference identity + an external camera -> a frame shard.

Output columns follow schemas/frame.v1.json: one synthesised frame per 1/fps of audio (frame count
``round(duration * fps)``, timestamps ``i / fps``), ``face_found`` true, ``fit_ok`` true. Identity (shape,
albedo, light, neck and eye poses) comes from the reference shard (see
:func:`hdtf3d.train.dataset.clip_identity`); every camera column is the median over the camera shard's
fitted frames, repeated. ``landmarks_px`` are the face model's embedded MediaPipe landmarks projected with
that camera; landmark ids the embedding does not hold (real FLAME embeds only some) keep the camera
shard's median detected landmark, so no value is NaN; ``reprojection_px`` is 0 (the projected landmarks
are exact) and ``det_box_xyxy`` is the landmarks' bounding box. The input audio is written next to the
shard as ``<stem>.wav`` (16 kHz mono), so the output is a complete shard + wav pair.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

import hdtf3d
from hdtf3d.checksums import sha256_file
from hdtf3d.errors import MediaError, ShardError
from hdtf3d.media.audio import load_audio, log_mel, mel_windows, wav_bytes
from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.publish import publish_clip
from hdtf3d.shards.reader import Shard, read_shard
from hdtf3d.shards.writer import ShardWriter
from hdtf3d.train.dataset import IDENTITY_COLUMNS, clip_identity
from hdtf3d.train.emotion import apply_emotion
from hdtf3d.train.geometry import FaceGeometry, project
from hdtf3d.train.model import AnimationNet, one_hot
from hdtf3d.train.trainer import load_checkpoint

CAMERA_MEDIAN_COLUMNS = ("cam_rotation", "cam_translation", "focal_px", "principal_point_px", "cam_weak_full")


@dataclass(frozen=True)
class AnimateConfig:
    """Options of one ``animate`` call."""

    fps: float = 25.0  #: output frame rate
    style: int = 0  #: style code index (0..num_styles-1; the checkpoint lists its speakers)
    emotion: str | None = None  #: emotion template name (None: no manipulation)
    emotion_weight: float = 0.0  #: w in [0, 1] of eq. 16


def predict_sequence(model: AnimationNet, mel: np.ndarray, style: int) -> tuple[np.ndarray, np.ndarray]:
    """mel windows (N, 16, 80) -> expression (N, 50), jaw (N, 3) float32.

    The sequence is cut into consecutive windows of the model's T frames; the last window is shifted
    back to end at frame N (its overlap keeps the earlier window's values); N < T is edge-padded.
    """
    t, n = model.config.window, mel.shape[0]
    if n < t:
        mel = np.concatenate([mel, np.repeat(mel[-1:], t - n, axis=0)])
    starts = list(range(0, max(1, len(mel) - t + 1), t))
    if starts[-1] + t < len(mel):
        starts.append(len(mel) - t)
    x = torch.from_numpy(np.stack([mel[s:s + t] for s in starts]).astype(np.float32))
    style_code = one_hot(torch.full((len(starts),), style, dtype=torch.int64), model.config.num_styles)
    model.eval()
    with torch.no_grad():
        e, j = model(x, style_code)
    expr = np.zeros((len(mel), e.shape[-1]), np.float32)
    jaw = np.zeros((len(mel), j.shape[-1]), np.float32)
    for k in reversed(range(len(starts))):  # earlier windows overwrite the overlap of the shifted last one
        expr[starts[k]:starts[k] + t], jaw[starts[k]:starts[k] + t] = e[k].numpy(), j[k].numpy()
    return expr[:n], jaw[:n]


def median_camera(shard: Shard) -> dict[str, np.ndarray]:
    """Median camera of a shard over frames with a fit (fit_ok or interpolated) and finite values.

    Returns each CAMERA_MEDIAN_COLUMNS array at its schema shape plus ``landmarks_px`` (478, 2) (median over
    face frames) and ``cam_weak``/``pose_global`` (median over face frames).
    """
    ok = shard.array("fit_ok") | shard.array("interpolated")
    for name in CAMERA_MEDIAN_COLUMNS:
        ok &= np.isfinite(shard.array(name).reshape(shard.num_frames, -1)).all(1)
    if not ok.any():
        raise ShardError(shard.path, "no frame with a fitted camera to take the camera from")
    out = {name: np.median(shard.array(name)[ok], axis=0) for name in CAMERA_MEDIAN_COLUMNS}
    if "cam_rotation" in out:  # rotations: the chordal L2 mean on SO(3), not a per-component median
        rot = Rotation.from_rotvec(shard.array("cam_rotation")[ok].astype(np.float64))
        out["cam_rotation"] = rot.mean().as_rotvec().astype(np.float32)
    found = shard.array("face_found")
    for name in ("landmarks_px", "cam_weak", "pose_global"):
        arr = shard.array(name)
        rows = found & np.isfinite(arr.reshape(shard.num_frames, -1)).all(1)
        if not rows.any():
            raise ShardError(shard.path, f"no face frame with a finite {name}")
        out[name] = np.median(arr[rows], axis=0)
    out["image_size"] = np.array([shard.metadata["width"], shard.metadata["height"]], np.int32)
    return out


def synth_columns(clip_id: str, timestamps: np.ndarray, expr: np.ndarray, jaw: np.ndarray,
                  ident: dict[str, np.ndarray], cam: dict[str, np.ndarray],
                  geometry: FaceGeometry) -> dict[str, np.ndarray]:
    """Schema columns of N synthesised frames.

    timestamps (N,), expr (N, 50), jaw (N, 3); ident from ``clip_identity``; cam from ``median_camera``.
    """
    n = len(timestamps)
    out = empty_columns(n)
    out["clip_id"][:] = clip_id
    out["timestamp_s"] = timestamps
    out["face_found"][:] = True
    out["fit_ok"][:] = True
    out["num_faces"][:] = 1
    out["det_score"][:] = 1.0
    out["landmark_confidence"][:] = 1.0
    out["reprojection_px"][:] = 0.0
    out["expression"], out["pose_jaw"] = expr, jaw
    for name in ("shape", *IDENTITY_COLUMNS):
        out[name][:] = ident[name]
    for name in (*CAMERA_MEDIAN_COLUMNS, "cam_weak", "pose_global", "image_size"):
        out[name][:] = cam[name]

    def rep(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.repeat(np.asarray(x, np.float32)[None], n, 0))

    with torch.no_grad():
        verts = geometry.vertices(rep(ident["shape"]), torch.from_numpy(expr), torch.from_numpy(jaw),
                                  rep(ident["pose_neck"]), rep(ident["pose_eye_left"]),
                                  rep(ident["pose_eye_right"]))
        px = project(geometry.landmarks(verts), rep(cam["cam_rotation"]), rep(cam["cam_translation"]),
                     rep(cam["focal_px"]), rep(cam["principal_point_px"])).numpy()
    landmarks = np.repeat(cam["landmarks_px"][None].astype(np.float32), n, 0)
    ids = np.asarray(geometry.embedding.landmark_ids, np.int64)
    landmarks[:, ids] = px
    if not np.isfinite(landmarks).all():
        raise ShardError(None, "projected landmarks are not finite (camera behind the face?)")
    out["landmarks_px"] = landmarks
    out["det_box_xyxy"] = np.concatenate([landmarks.min(1), landmarks.max(1)], axis=1)

    return out


def animate(audio_path: Path, checkpoint: Path, reference: Path, camera_from: Path, out_path: Path,
            geometry: FaceGeometry, config: AnimateConfig, templates: np.ndarray | None = None,
            assets: dict[str, Any] | None = None, demo_assets: bool = False) -> dict[str, Any]:
    """Write ``out_path`` (+ ``<stem>.wav``) and return a summary (frames, duration, files).

    templates: the (50,) emotion template when ``config.emotion`` is set. assets: the asset description
    stored in the shard metadata (``AssetSet.describe()``).
    """
    ckpt = load_checkpoint(checkpoint)
    if not 0 <= config.style < ckpt.model.config.num_styles:
        raise ShardError(checkpoint, f"style {config.style} outside 0..{ckpt.model.config.num_styles - 1}")
    audio = load_audio(audio_path)
    if audio is None or audio.samples.size == 0:
        raise MediaError(audio_path, "no audio stream")
    n = int(round(audio.duration_s * config.fps))
    if n < 1:
        raise MediaError(audio_path, f"audio of {audio.duration_s:.3f} s is shorter than one frame")
    timestamps = np.arange(n, dtype=np.float64) / config.fps
    mel = mel_windows(log_mel(audio.samples, audio.sample_rate), timestamps)
    expr, jaw = predict_sequence(ckpt.model, mel, config.style)
    if config.emotion is not None:
        if templates is None:
            raise ValueError("an emotion needs its template")
        expr = apply_emotion(expr, templates, config.emotion_weight)

    ref = read_shard(reference)
    cols = {name: ref.array(name) for name in ("shape", *IDENTITY_COLUMNS)}
    ident = clip_identity(ref.metadata, cols, ref.array("face_found"), reference)
    cam = median_camera(read_shard(camera_from))

    out = synth_columns(out_path.stem, timestamps, expr, jaw, ident, cam, geometry)

    wav_path = out_path.with_suffix(".wav")
    if wav_path.resolve() == Path(audio_path).resolve():
        raise ShardError(out_path, f"the output's audio {wav_path.name} would overwrite the input audio: "
                                   "choose another -o name")
    settings = {**asdict(config), "checkpoint_step": int(ckpt.state["step"])}
    metadata = {
        "clip_id": out_path.stem, "hdtf3d_version": hdtf3d.__version__,
        "source": {"kind": "animate", "audio": str(audio_path), "audio_sha256": sha256_file(audio_path),
                   "checkpoint": str(checkpoint), "checkpoint_sha256": sha256_file(checkpoint),
                   "reference": str(reference), "camera_from": str(camera_from),
                   "style_speaker": ckpt.speakers[config.style], **settings},
        "fps": float(config.fps), "width": int(cam["image_size"][0]), "height": int(cam["image_size"][1]),
        "num_frames": n, "assets": assets or {}, "demo_assets": bool(demo_assets),
        "config_hash": hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16],
        "identity": {k: [float(v) for v in ident[k]] for k in ("shape", "albedo", "light_sh")},
        "audio": {"present": True, "file": wav_path.name, "sample_rate": audio.sample_rate,
                  "num_samples": int(audio.samples.shape[0])},
    }
    def write(path: Path) -> None:
        with ShardWriter(path, metadata) as writer:
            writer.write_batch(out)

    publish_clip(out_path.parent, out_path.stem, wav_bytes(audio.samples, audio.sample_rate), write)
    return {"shard": str(out_path), "wav": str(wav_path), "frames": n, "duration_s": audio.duration_s,
            "fps": config.fps, "style": config.style, "style_speaker": ckpt.speakers[config.style],
            "emotion": config.emotion, "emotion_weight": config.emotion_weight,
            "landmarks_projected": len(geometry.embedding.landmark_ids)}

"""Inference (paper §3.4): audio + style + reference identity + an external camera -> a frame shard.

Eq. 14: ``M(beta^r, theta~, psi)`` with ``theta~ = (theta^{r,neck}, theta^{r,eye}, theta~_jaw)``: psi and
jaw come from the network; shape beta, albedo, light, neck and eye poses from the reference (see
:func:`hdtf3d.train.dataset.clip_identity`: beta from the shard's identity, the others from its first
face frame where all are finite); the head pose is the camera of an external video.

Camera: ``--camera-from``'s fitted camera (frames with fit_ok or interpolated and a finite camera)
followed frame by frame: each output frame time ``i / fps`` is mapped onto the camera clip's time
line and the camera is interpolated there (rotation by spherical linear interpolation, translation,
focal, principal point and full-frame weak camera linearly). When the audio is longer than the camera
clip the camera plays back and forth (ping-pong: forwards, then backwards, ...), so the head keeps
moving without a jump; a one-frame camera is held. See :func:`resample_camera`.

Output rows follow the frame schema: one synthesised frame per 1/fps of audio (frame count
``round(duration * fps)``, timestamps ``i / fps``). Nothing in them was detected or fitted, so the
measurement flags are false (``face_found``, ``fit_ok``, ``interpolated``; ``num_faces`` -1) and the
measurements are NaN: ``det_box_xyxy``, ``det_score``, ``landmark_confidence``, ``reprojection_px``,
the encoder's ``cam_weak`` / ``pose_global``. The model parameters and the camera are finite in every
row; ``landmarks_px`` holds the synthesised face's landmarks projected with the frame's camera (the ids
the face model's embedding holds; NaN for the others). The metadata says ``source.kind = "animate"``
and ``synthesised: true``. The input audio is written next to the shard as ``<stem>.wav`` (16 kHz
mono), so the output is a complete shard + wav pair.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

import hdtf3d
from hdtf3d.checksums import sha256_file
from hdtf3d.errors import MediaError, ShardError
from hdtf3d.media.audio import load_audio, wav_bytes
from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.layout import layout_of_shard
from hdtf3d.shards.publish import publish_clip
from hdtf3d.shards.reader import Shard, read_shard
from hdtf3d.shards.writer import ShardWriter
from hdtf3d.train.checkpoints import load_checkpoint
from hdtf3d.train.dataset import IDENTITY_COLUMNS, clip_identity
from hdtf3d.train.emotion import apply_emotion
from hdtf3d.train.geometry import FaceGeometry, project
from hdtf3d.train.inference import NEUTRAL, predict_at, resolve_style, style_names

SPEAKER_MEANS = ("style", "reference")  #: where an animation's mean psi/jaw comes from (AnimateConfig)


@dataclass(frozen=True)
class AnimateConfig:
    """Options of one ``animate`` call."""

    fps: float = 25.0  #: output frame rate (the network runs at its own, 25 fps, and is interpolated)
    style: str | int = NEUTRAL  #: style code: index, training speaker, or "neutral" (unseen speakers)
    emotion: str | None = None  #: emotion template name (None: no manipulation)
    emotion_weight: float = 0.0  #: w in [0, 1] of eq. 16
    #: the speaker's mean psi/jaw the network's output is added to: "style" (the style's stored mean; the
    #: training mean for "neutral") or "reference" (the mean over the --reference's face frames: an unseen
    #: speaker's own resting mouth, as ``evaluate``'s speaker reference)
    speaker_mean: str = "style"


@dataclass(frozen=True)
class CameraTrack:
    """A shard's fitted camera over time: M frames with a finite fit, times ascending.

    times (M,) s; cam_rotation, cam_translation, cam_weak_full (M, 3); focal_px (M,);
    principal_point_px (M, 2); image_size (2,) = (width, height).
    """

    times: np.ndarray
    cam_rotation: np.ndarray
    cam_translation: np.ndarray
    cam_weak_full: np.ndarray
    focal_px: np.ndarray
    principal_point_px: np.ndarray
    image_size: np.ndarray


CAMERA_COLUMNS = ("cam_rotation", "cam_translation", "cam_weak_full", "focal_px", "principal_point_px")


def camera_track(shard: Shard) -> CameraTrack:
    """The fitted camera of every frame with fit_ok or interpolated and finite camera columns."""
    ok = shard.array("fit_ok") | shard.array("interpolated")
    for name in CAMERA_COLUMNS:
        ok &= np.isfinite(shard.array(name).reshape(shard.num_frames, -1)).all(1)
    if not ok.any():
        raise ShardError(shard.path, "no frame with a fitted camera to take the camera from")
    cols = {name: shard.array(name)[ok].astype(np.float64) for name in CAMERA_COLUMNS}
    size = np.array([shard.metadata["width"], shard.metadata["height"]], np.int32)
    return CameraTrack(times=shard.array("timestamp_s")[ok].astype(np.float64), image_size=size, **cols)


def pingpong_times(times: np.ndarray, start: float, span: float) -> np.ndarray:
    """Output times (N,) s -> times on a camera clip [start, start + span] played back and forth."""
    if span <= 0:
        return np.full_like(times, start, dtype=np.float64)
    u = np.mod(np.asarray(times, np.float64), 2.0 * span)
    return start + np.where(u > span, 2.0 * span - u, u)


def resample_camera(track: CameraTrack, times: np.ndarray) -> dict[str, np.ndarray]:
    """The camera at output times (N,) (0 = the camera clip's first fitted frame), ping-pong beyond.

    Returns CAMERA_COLUMNS arrays (N, ...) float32: rotations by Slerp between the neighbouring fitted
    frames, everything else linearly (gaps between fitted frames are bridged the same way).
    """
    t0, t1 = float(track.times[0]), float(track.times[-1])
    q = pingpong_times(times, t0, t1 - t0)
    out: dict[str, np.ndarray] = {}
    if len(track.times) == 1:
        for name in CAMERA_COLUMNS:
            out[name] = np.repeat(getattr(track, name)[:1], len(q), axis=0).astype(np.float32)
        return out
    slerp = Slerp(track.times, Rotation.from_rotvec(track.cam_rotation))
    out["cam_rotation"] = slerp(np.clip(q, t0, t1)).as_rotvec().astype(np.float32)
    for name in ("cam_translation", "cam_weak_full", "focal_px", "principal_point_px"):
        v = getattr(track, name).reshape(len(track.times), -1)
        cols = [np.interp(q, track.times, v[:, k]) for k in range(v.shape[1])]
        out[name] = np.stack(cols, 1).reshape(len(q), *getattr(track, name).shape[1:]).astype(np.float32)
    return out


def synth_columns(clip_id: str, timestamps: np.ndarray, expr: np.ndarray, jaw: np.ndarray,
                  ident: dict[str, np.ndarray], cam: dict[str, np.ndarray], image_size: np.ndarray,
                  geometry: FaceGeometry) -> dict[str, np.ndarray]:
    """Schema columns of N synthesised frames (measurement columns NaN, flags false).

    timestamps (N,), expr (N, 50), jaw (N, 3); ident from ``clip_identity``; cam from
    ``resample_camera`` (N rows); image_size (2,).
    """
    n = len(timestamps)
    out = empty_columns(n)
    out["clip_id"][:] = clip_id
    out["timestamp_s"] = timestamps
    out["expression"], out["pose_jaw"] = expr, jaw
    for name in ("shape", *IDENTITY_COLUMNS):
        out[name][:] = np.reshape(ident[name], out[name].shape[1:])  # light_sh (27,) -> (9, 3)
    for name in CAMERA_COLUMNS:
        out[name] = cam[name]
    out["image_size"][:] = image_size

    def rep(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.repeat(np.asarray(x, np.float32)[None], n, 0))

    with torch.no_grad():
        verts = geometry.vertices(rep(ident["shape"]), torch.from_numpy(expr), torch.from_numpy(jaw),
                                  rep(ident["pose_neck"]), rep(ident["pose_eye_left"]),
                                  rep(ident["pose_eye_right"]))
        px = project(geometry.landmarks(verts), torch.from_numpy(cam["cam_rotation"]),
                     torch.from_numpy(cam["cam_translation"]), torch.from_numpy(cam["focal_px"]),
                     torch.from_numpy(cam["principal_point_px"])).numpy()
    if not np.isfinite(px).all():
        raise ShardError(None, "projected landmarks are not finite (camera behind the face?)")
    landmarks = np.full((n, out["landmarks_px"].shape[1], 2), np.nan, np.float32)
    landmarks[:, np.asarray(geometry.embedding.landmark_ids, np.int64)] = px
    out["landmarks_px"] = landmarks
    return out


def reference_mean(ref: Shard, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Mean psi (50,) and jaw (3,) over the reference shard's face frames with finite values."""
    expr, jaw = ref.array("expression"), ref.array("pose_jaw")
    ok = ref.array("face_found") & np.isfinite(expr).all(1) & np.isfinite(jaw).all(1)
    if not ok.any():
        raise ShardError(path, "the reference has no face frame with an expression and jaw to take the "
                               "speaker's mean from (--speaker-mean style does not need one)")
    return expr[ok].mean(0).astype(np.float32), jaw[ok].mean(0).astype(np.float32)


def animate(audio_path: Path, checkpoint: Path, reference: Path, camera_from: Path, out_path: Path,
            geometry: FaceGeometry, config: AnimateConfig, templates: np.ndarray | None = None,
            assets: dict[str, Any] | None = None, demo_assets: bool = False,
            inputs: dict[str, str] | None = None) -> dict[str, Any]:
    """Write ``out_path`` (+ ``<stem>.wav``) and return a summary (frames, duration, files).

    templates: the (50,) emotion template when ``config.emotion`` is set. assets: the asset description
    stored in the shard metadata (``AssetSet.describe()``). inputs: what the metadata records as
    ``reference`` / ``camera_from`` (the user's files when the shards were tracked from them).
    """
    ckpt = load_checkpoint(checkpoint)
    style = resolve_style(ckpt, config.style)
    style_name = style_names(ckpt)[style]
    audio = load_audio(audio_path)
    if audio is None or audio.samples.size == 0:
        raise MediaError(audio_path, "no audio stream")
    n = int(round(audio.duration_s * config.fps))
    if n < 1:
        raise MediaError(audio_path, f"audio of {audio.duration_s:.3f} s is shorter than one frame")
    timestamps = np.arange(n, dtype=np.float64) / config.fps
    if config.speaker_mean not in SPEAKER_MEANS:
        raise ValueError(f"speaker_mean must be one of {SPEAKER_MEANS}, not {config.speaker_mean!r}")
    ref = read_shard(reference)
    own = reference_mean(ref, reference) if config.speaker_mean == "reference" else None
    expr, jaw = predict_at(ckpt, audio.samples, audio.sample_rate, timestamps, style, offset=own)
    if config.emotion is not None:
        if templates is None:
            raise ValueError("an emotion needs its template")
        expr = apply_emotion(expr, templates, config.emotion_weight)

    cols = {name: ref.array(name) for name in ("shape", *IDENTITY_COLUMNS)}
    ident = clip_identity(ref.metadata, cols, ref.array("face_found"), reference)
    track = camera_track(read_shard(camera_from))
    cam = resample_camera(track, timestamps)

    out = synth_columns(out_path.stem, timestamps, expr, jaw, ident, cam, track.image_size, geometry)

    # DIR/frames/x.parquet: into that dataset folder; else the shard and its wav side by side
    layout = layout_of_shard(out_path)
    wav_path = layout.wav(out_path.stem)
    if wav_path.resolve() == Path(audio_path).resolve():
        raise ShardError(out_path, f"the output's audio {wav_path.name} would overwrite the input audio: "
                                   "choose another -o name")
    settings = {**asdict(config), "checkpoint_step": int(ckpt.state["step"])}
    metadata = {
        "clip_id": out_path.stem, "hdtf3d_version": hdtf3d.__version__,
        "source": {"kind": "animate", "audio": str(audio_path), "audio_sha256": sha256_file(audio_path),
                   "checkpoint": str(checkpoint), "checkpoint_sha256": sha256_file(checkpoint),
                   "reference": str(reference), "camera_from": str(camera_from), **(inputs or {}),
                   "camera_frames": len(track.times), "camera_beyond_span": "ping-pong",
                   "camera_span_s": float(track.times[-1] - track.times[0]),
                   "style_speaker": style_name, **settings},
        "synthesised": True,
        "fps": float(config.fps), "width": int(track.image_size[0]), "height": int(track.image_size[1]),
        "num_frames": n, "assets": assets or {}, "demo_assets": bool(demo_assets),
        "config_hash": hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16],
        "identity": {k: [float(v) for v in ident[k]] if np.isfinite(ident[k]).all() else None
                     for k in ("shape", "albedo", "light_sh")},  # None: not measured (encoders off)
        "audio": {"present": True, "file": wav_path.name, "sample_rate": audio.sample_rate,
                  "num_samples": int(audio.samples.shape[0])},
    }
    def write(path: Path) -> None:
        with ShardWriter(path, metadata) as writer:
            writer.write_batch(out)

    publish_clip(layout.root, out_path.stem, wav_bytes(audio.samples, audio.sample_rate), write, layout)
    return {"shard": str(out_path), "wav": str(wav_path), "frames": n, "duration_s": audio.duration_s,
            "fps": config.fps, "style": style, "style_speaker": style_name,
            "emotion": config.emotion, "emotion_weight": config.emotion_weight,
            "landmarks_projected": len(geometry.embedding.landmark_ids), "camera_frames": len(track.times),
            "camera_span_s": float(track.times[-1] - track.times[0]),
            "camera_pingpong": bool(timestamps[-1] > track.times[-1] - track.times[0])}

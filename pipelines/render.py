"""`hdtf3d render`: overlay a shard on its source video (PyAV encode, audio muxed back in)."""

from __future__ import annotations

import wave
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

from hdtf3d.assets.registry import AssetSet
from hdtf3d.errors import AssetError, ShardError
from hdtf3d.face_model.flame import FaceModel, load_face_model
from hdtf3d.face_model.landmarks import load_mediapipe_embedding
from hdtf3d.media.decode import iter_frame_batches
from hdtf3d.shards.reader import Shard, read_shard
from hdtf3d.viz.draw import DEFAULT_STYLE, OverlayStyle, contact_sheet, draw_overlay, mesh_edges
from hdtf3d.viz.geometry import FrameParams, posed_pixels

_PARAM_COLUMNS = (
    "expression",
    "pose_jaw",
    "pose_neck",
    "pose_eye_left",
    "pose_eye_right",
    "cam_rotation",
    "cam_translation",
    "focal_px",
    "principal_point_px",
)


@dataclass(frozen=True)
class RenderResult:
    """What was written."""

    video_path: Path | None
    png_path: Path | None
    frames_written: int


def _check_face_model(shard: Shard, assets: AssetSet) -> None:
    made_with = shard.metadata.get("assets", {}).get("face_model", {}).get("sha256")
    current = assets.describe()["face_model"]["sha256"]
    if made_with and made_with != current:
        raise AssetError(
            assets.path("face_model"),
            f"the shard was made with face model sha256 {made_with[:12]}, "
            f"this one is {current[:12]}: pass the same --assets",
        )


def _shard_params(shard: Shard, clip_shape: np.ndarray) -> FrameParams:
    cols = {name: shard.array(name).astype(np.float64) for name in _PARAM_COLUMNS}
    return FrameParams(shape=clip_shape, **cols)


def _read_wav(path: Path) -> tuple[np.ndarray, int]:
    with wave.open(str(path), "rb") as w:
        data = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2")
        return data.copy(), w.getframerate()


def render_shard(
    shard_path: Path,
    video: Path,
    assets: AssetSet,
    out_video: Path | None,
    png_grid: Path | None = None,
    every: int = 1,
    style: OverlayStyle = DEFAULT_STYLE,
    grid_tiles: int = 12,
) -> RenderResult:
    """Render every ``every``-th frame of the shard's clip with detected/projected landmarks + wireframe."""
    shard = read_shard(shard_path)
    _check_face_model(shard, assets)
    md = shard.metadata
    data = load_face_model(assets.path("face_model"))
    emb = load_mediapipe_embedding(assets.path("mediapipe_embedding"))
    model = FaceModel(data, n_shape=shard.array("shape").shape[1], n_expr=shard.array("expression").shape[1])
    clip_shape = np.asarray(md["identity"]["shape"], np.float64)
    params = _shard_params(shard, clip_shape)
    detected = shard.array("landmarks_px")
    interpolated = shard.array("interpolated")
    low_conf = shard.array("low_confidence")
    n = shard.num_frames
    edges = mesh_edges(data.faces)
    src = md["source"]
    clip_id = str(md["clip_id"])
    fps = float(md["fps"])
    grid_every = max(1, n // grid_tiles)
    tiles: list[np.ndarray] = []

    container = stream = astream = None
    audio_samples, audio_rate = np.zeros(0, np.int16), 16000
    if out_video is not None:
        out_video.parent.mkdir(parents=True, exist_ok=True)
        container = av.open(str(out_video), "w")
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        stream.width, stream.height = int(md["width"]) // 2 * 2, int(md["height"]) // 2 * 2
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "20", "preset": "veryfast"}
        wav_name = md.get("audio", {}).get("file")
        wav = shard_path.parent / wav_name if wav_name else None
        if wav is not None and wav.exists() and every == 1:
            audio_samples, audio_rate = _read_wav(wav)
            astream = container.add_stream("aac", rate=audio_rate)
            astream.layout = "mono"  # type: ignore[attr-defined]
    written = 0
    for batch in iter_frame_batches(video, 32, src.get("start_s"), src.get("end_s")):
        idx = batch.frame_indices
        if idx[-1] >= n:
            raise ShardError(shard_path, f"video {video} has more frames than the shard ({n})")
        sel = [i for i, f in enumerate(idx) if f % every == 0 or f % grid_every == 0]
        if not sel:
            continue
        sub = idx[sel]
        sub_params = FrameParams(shape=params.shape, **{k: getattr(params, k)[sub] for k in _PARAM_COLUMNS})
        v_px, l_px = posed_pixels(model, data, emb, sub_params)
        for j, (i, f) in enumerate(zip(sel, sub, strict=True)):
            img = draw_overlay(
                batch.images[i],
                detected[f],
                l_px[j],
                v_px[j],
                edges,
                f"{clip_id} #{f}",
                bool(interpolated[f]),
                bool(low_conf[f]),
                style,
            )
            if f % grid_every == 0 and len(tiles) < grid_tiles:
                tiles.append(img)
            if container is not None and stream is not None and f % every == 0:
                frame = av.VideoFrame.from_ndarray(img[: stream.height, : stream.width], format="rgb24")
                for packet in stream.encode(frame):
                    container.mux(packet)
                written += 1
    if container is not None and stream is not None:
        for packet in stream.encode():
            container.mux(packet)
        if astream is not None:
            _mux_audio(container, astream, audio_samples, audio_rate)
        container.close()
    if png_grid is not None and tiles:
        png_grid.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(png_grid), cv2.cvtColor(contact_sheet(tiles), cv2.COLOR_RGB2BGR))
    return RenderResult(out_video, png_grid if tiles else None, written)


def _mux_audio(
    container: av.container.OutputContainer,
    astream: av.audio.stream.AudioStream,
    samples: np.ndarray,
    rate: int,
) -> None:
    """Encode int16 mono samples (S,) into the audio stream."""
    chunk = 1024
    for s in range(0, samples.shape[0], chunk):
        frame = av.AudioFrame.from_ndarray(samples[None, s : s + chunk], format="s16", layout="mono")
        frame.sample_rate = rate
        for packet in astream.encode(frame):
            container.mux(packet)
    for packet in astream.encode():
        container.mux(packet)

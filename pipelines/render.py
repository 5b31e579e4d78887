"""`hdtf3d render`: the shaded face model of a shard, alone or next to the overlay on its source video.

Without a video: the posed face model of every row (software rasteriser, see pipelines/render_model.py)
in the shard's camera or a front view, one output frame per shard row at the shard's fps, the shard's
audio muxed in: works for tracked shards and for ``animate`` output. With ``video`` (the shard's
source, sha256 checked): side by side, the source with detected/projected landmarks and wireframe on
the left and the shaded model in the shard's camera on the right.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hdtf3d.assets.registry import AssetSet
from hdtf3d.checksums import sha256_file
from hdtf3d.errors import AssetError, MediaError, ShardError
from hdtf3d.face_model.loaded import FaceAssets, load_face_assets
from hdtf3d.media.audio import load_audio
from hdtf3d.media.decode import iter_frame_batches
from hdtf3d.safe_paths import check_inside
from hdtf3d.shards.layout import layout_of_shard, wav_for_shard
from hdtf3d.shards.reader import Shard, read_shard
from hdtf3d.viz.draw import DEFAULT_STYLE, OverlayStyle, contact_sheet, draw_overlay, mesh_edges
from hdtf3d.viz.geometry import FrameParams, posed_pixels
from hdtf3d.viz.video_out import OverlayVideoWriter
from pipelines.render_model import ModelFrames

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


def _overlays(
    shard: Shard, video: Path, face: FaceAssets, keep: Callable[[int], bool], style: OverlayStyle
) -> Iterator[tuple[int, np.ndarray]]:
    """(frame_index, overlay image) for the frames ``keep`` selects, in order; checks alignment."""
    md, n = shard.metadata, shard.num_frames
    model = face.model(shard.array("shape").shape[1], shard.array("expression").shape[1])
    params = _shard_params(shard, np.asarray(md["identity"]["shape"], np.float64))
    detected, interp, low = (
        shard.array("landmarks_px"),
        shard.array("interpolated"),
        shard.array("low_confidence"),
    )
    edges = mesh_edges(face.data.faces)
    clip_id, src = str(md["clip_id"]), md["source"]
    decoded = 0
    for batch in iter_frame_batches(video, 32, src.get("start_s"), src.get("end_s")):
        idx = batch.frame_indices
        decoded = int(idx[-1]) + 1
        if decoded > n:
            raise MediaError(video, f"has more frames in the clip interval than the shard ({n})")
        sel = [i for i, f in enumerate(idx) if keep(int(f))]
        if not sel:
            continue
        sub = idx[sel]
        sub_params = FrameParams(shape=params.shape, **{k: getattr(params, k)[sub] for k in _PARAM_COLUMNS})
        v_px, l_px = posed_pixels(model, face.data, face.embedding, sub_params)
        for j, (i, f) in enumerate(zip(sel, sub, strict=True)):
            flags = bool(interp[f]), bool(low[f])
            img = draw_overlay(
                batch.images[i], detected[f], l_px[j], v_px[j], edges, f"{clip_id} #{f}", *flags, style
            )
            yield int(f), img
    if decoded < n:
        raise MediaError(video, f"has {decoded} frames in the clip interval, the shard {n}")


def shard_wav(shard_path: Path, metadata: dict) -> Path | None:
    """The shard's audio file through the folder layout (None when it has none or the file is missing);
    ShardError when it is a symbolic link out of the shard's folder (never read)."""
    audio = metadata.get("audio")
    if isinstance(audio, dict) and not audio.get("present", True):
        return None
    wav = wav_for_shard(shard_path)
    if not wav.exists():
        return None
    return check_inside(layout_of_shard(shard_path).root, wav)


def _side_by_side(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    h = max(left.shape[0], right.shape[0])
    pad = [np.pad(x, ((0, h - x.shape[0]), (0, 0), (0, 0))) for x in (left, right)]
    return np.concatenate(pad, axis=1)


def render_shard(
    shard_path: Path,
    video: Path | None,
    assets: AssetSet,
    out_video: Path | None,
    png_grid: Path | None = None,
    every: int = 1,
    style: OverlayStyle = DEFAULT_STYLE,
    grid_tiles: int = 12,
    view: str = "camera",
) -> RenderResult:
    """Render every ``every``-th row of a shard: the shaded model, next to the overlay when ``video``.

    The video must be the shard's source (sha256 checked) with the same frame count in the clip interval.
    Frames are written at the shard's constant fps (variable-frame-rate sources are re-timed). ``view``
    (camera or front) applies without a video; next to the video the model is drawn in its camera.
    """
    shard = read_shard(shard_path)
    _check_face_model(shard, assets)
    md = shard.metadata
    if video is not None:
        want = md.get("source", {}).get("sha256")
        if want and sha256_file(video) != want:
            raise MediaError(video, f"is not the source video of {shard_path.name} (sha256 differs)")
    face = load_face_assets(assets.path("face_model"), assets.path("mediapipe_embedding"))
    n = shard.num_frames
    grid_every = max(1, n // grid_tiles)
    params = _shard_params(shard, np.asarray(md["identity"]["shape"], np.float64))
    model_frames = ModelFrames(shard, face, params, view if video is None else "camera")
    rows = np.arange(n)
    keep = (rows % every == 0) | (rows % grid_every == 0)
    frames: Iterator[tuple[int, np.ndarray]]
    if video is None:
        frames = model_frames.iter_all(keep, str(md["clip_id"]))
        width, height = model_frames.size
    else:
        def paired() -> Iterator[tuple[int, np.ndarray]]:
            for f, img in _overlays(shard, video, face, lambda f: bool(keep[f]), style):
                yield f, _side_by_side(img, model_frames.render(np.array([f]), ["model"])[0])

        frames = paired()
        width, height = int(md["width"]) * 2, int(md["height"])
    writer = None
    if out_video is not None:
        wav = shard_wav(shard_path, md)
        audio = load_audio(wav) if wav is not None and every == 1 else None
        writer = OverlayVideoWriter(out_video, width, height, float(md["fps"]) / every,
                                    audio.samples if audio is not None else None)  # fmt: skip
    tiles: list[np.ndarray] = []
    try:
        for f, img in frames:
            if f % grid_every == 0 and len(tiles) < grid_tiles:
                tiles.append(img)
            if writer is not None and f % every == 0:
                writer.add(img)
        if writer is not None:
            writer.close()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    if png_grid is not None and tiles:
        png_grid.parent.mkdir(parents=True, exist_ok=True)
        tmp = png_grid.with_name(f".{png_grid.stem}.tmp{png_grid.suffix}")
        if not cv2.imwrite(str(tmp), cv2.cvtColor(contact_sheet(tiles), cv2.COLOR_RGB2BGR)):
            raise ShardError(png_grid, "could not write the contact sheet (unsupported extension?)")
        os.replace(tmp, png_grid)
    return RenderResult(out_video, png_grid if tiles else None, writer.frames if writer is not None else 0)

"""Per clip, a contact sheet of the worst frames by residual with the overlay drawn (``hdtf3d report``).

The frames are decoded again from the shard's source video (``metadata.source.path``, same interval);
each tile shows the detected MediaPipe landmarks (green), the face model's projected landmarks (red)
when the face model that made the shard is at hand, the frame number, its residual and the
low-confidence / interpolated flags. Without the source video there is no sheet, and the report says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hdtf3d.shards.reader import Shard
from hdtf3d.viz.draw import contact_sheet, draw_overlay

if TYPE_CHECKING:
    from hdtf3d.face_model.loaded import FaceAssets

WORST_FRAMES = 8  #: tiles per sheet
PARAM_COLUMNS = ("expression", "pose_jaw", "pose_neck", "pose_eye_left", "pose_eye_right", "cam_rotation",
                 "cam_translation", "focal_px", "principal_point_px")  # fmt: skip


def worst_frames(shard: Shard, k: int = WORST_FRAMES) -> np.ndarray:
    """Frame indices of the ``k`` largest finite residuals, in frame order."""
    res = shard.array("reprojection_px").astype(np.float64)
    idx = np.flatnonzero(np.isfinite(res))
    worst = idx[np.argsort(-res[idx], kind="stable")[:k]]
    return np.sort(worst)


def _projected(shard: Shard, face: FaceAssets, frames: np.ndarray) -> np.ndarray:
    """Projected model landmarks (len(frames), K, 2) of ``frames`` (NaN where not fitted)."""
    from hdtf3d.viz.geometry import FrameParams, posed_pixels

    cols = {name: shard.array(name).astype(np.float64)[frames] for name in PARAM_COLUMNS}
    shape = np.asarray(shard.metadata["identity"]["shape"], np.float64)
    model = face.model(shape.shape[0], cols["expression"].shape[1])
    return posed_pixels(model, face.data, face.embedding, FrameParams(shape=shape, **cols))[1]


def worst_frames_sheet(
    shard: Shard, out_dir: Path, face: FaceAssets | None = None, face_sha256: str | None = None
) -> tuple[Path | None, str]:
    """Write ``out_dir/<clip>_worst.png``; returns (path or None, a one-line caption or the reason)."""
    import cv2

    from hdtf3d.errors import MediaError
    from hdtf3d.media.decode import iter_frame_batches

    source = shard.metadata.get("source") or {}
    video = Path(str(source.get("path", "")))
    frames = worst_frames(shard)
    if not frames.size:
        return None, "no fitted frame: no residual to rank"
    if not video.is_file():
        return None, f"source video {video} not found: no pictures"
    made_with = ((shard.metadata.get("assets") or {}).get("face_model") or {}).get("sha256")
    use_model = face is not None and made_with is not None and made_with == face_sha256
    projected = _projected(shard, face, frames) if use_model and face is not None else None
    wanted = {int(f): j for j, f in enumerate(frames)}
    images: dict[int, np.ndarray] = {}
    detected, res = shard.array("landmarks_px"), shard.array("reprojection_px")
    interp, low = shard.array("interpolated"), shard.array("low_confidence")
    clip_id = str(shard.metadata["clip_id"])
    try:
        for batch in iter_frame_batches(video, 32, source.get("start_s"), source.get("end_s")):
            for image, f in zip(batch.images, batch.frame_indices, strict=True):
                if int(f) in wanted:
                    j = wanted[int(f)]
                    images[int(f)] = draw_overlay(
                        image, detected[f], None if projected is None else projected[j], None, None,
                        f"{clip_id} #{f} {res[f]:.1f}px", bool(interp[f]), bool(low[f]),
                    )  # fmt: skip
            if len(images) == len(wanted) or int(batch.frame_indices[-1]) >= int(frames[-1]):
                break
    except MediaError as err:
        return None, f"cannot decode the source video again: {err.reason}"
    if len(images) != len(wanted):
        return None, f"source video {video} has fewer frames than the shard: no pictures"
    sheet = contact_sheet([images[int(f)] for f in frames], columns=4, tile_width=280)
    path = out_dir / f"{clip_id}_worst.png"
    if not cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        return None, f"cannot write {path}"
    model_note = (
        "green: detected landmarks, magenta: the fitted model projected"
        if projected is not None
        else "green: detected landmarks (the face model that made the shard is not at hand: no projection)"
    )
    return path, f"{len(frames)} worst frames by residual; {model_note}"

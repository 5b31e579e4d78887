"""DECA/EMOCA-style square encoder crops from the tracked landmarks.

DECA ``bbox2point(type='kpt68')``: the landmarks' axis-aligned box gives the centre and
side = mean(w, h) * 1.1; the crop side is that times ``scale`` = 1.25, resized to 224x224.  The
2x3 affine (full-frame continuous pixels → crop continuous pixels) is kept so the encoder's
crop-space camera can be mapped back to the frame.
"""

from __future__ import annotations

import numpy as np

from hdtf3d.perception.config import CropConfig
from hdtf3d.perception.roi import RotatedRect, rect_to_affine, warp
from hdtf3d.types import EncoderCrops, FaceTrack, FrameBatch


def crop_rects(landmarks: np.ndarray, config: CropConfig) -> tuple[np.ndarray, np.ndarray]:
    """Crop centres ``(B, 2)`` and sides ``(B,)`` in frame pixels from ``landmarks (B, K, 2)``.

    Rows with non-finite landmarks give NaN.
    """
    with np.errstate(invalid="ignore"):
        lo = np.min(landmarks, axis=1)
        hi = np.max(landmarks, axis=1)
    wh = hi - lo
    if config.box_side == "mean":
        side = wh.mean(axis=1)
    elif config.box_side == "max":
        side = wh.max(axis=1)
    else:
        raise ValueError(f"CropConfig.box_side must be 'mean' or 'max', got {config.box_side!r}")
    side = side * config.box_factor * config.scale
    centre = 0.5 * (lo + hi)
    centre[:, 1] += config.centre_shift_y * side
    return centre, side


def make_encoder_crops(
    frames: FrameBatch, track: FaceTrack, config: CropConfig | None = None
) -> EncoderCrops:
    """Square RGB crops ``(B, S, S, 3)`` float32 in [0, 1] and their affines ``(B, 2, 3)``.

    Frames without a tracked face get a zero crop, a NaN affine and ``valid = False``.
    """
    config = config or CropConfig()
    b, s = len(frames), config.size
    images = np.zeros((b, s, s, 3), np.float32)
    affine = np.full((b, 2, 3), np.nan)
    valid = np.zeros(b, bool)
    centre, side = crop_rects(track.landmarks.astype(np.float64), config)
    for i in range(b):
        if not (track.found[i] and np.isfinite(side[i]) and side[i] > 1.0):
            continue
        rect = RotatedRect(float(centre[i, 0]), float(centre[i, 1]), float(side[i]), float(side[i]), 0.0)
        affine[i] = rect_to_affine(rect, s, s)
        images[i] = warp(frames.images[i], affine[i], s, s, border="zero").astype(np.float32) / 255.0
        valid[i] = True
    return EncoderCrops(images, affine, valid)

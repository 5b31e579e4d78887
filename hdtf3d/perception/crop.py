"""DECA/EMOCA-style square encoder crops from the tracked landmarks.

DECA ``bbox2point(type='kpt68')``: the landmarks' axis-aligned box gives the centre and
side = mean(w, h) * 1.1; the crop side is that times ``scale`` = 1.25, resized to 224x224.  The
2x3 affine (full-frame continuous pixels → crop continuous pixels) is kept so the encoder's
crop-space camera can be mapped back to the frame.

EMOCA's video pipeline takes that box from the 68 FAN (iBUG 300-W) landmarks. By default
(``CropConfig.box_points = "ibug68"``) we build the same 68 points from the MediaPipe mesh with the
published MediaPipe→dlib-68 correspondence (Peizhi Yan, github.com/PeizhiYan/Mediapipe_2_Dlib_Landmarks,
2024: one mesh point per iBUG point, or the mean of two); ``"all"`` uses every tracked point (the box
then reaches the forehead: on the demo clip ~10 % larger and shifted up, see docs/assets.md).
"""

from __future__ import annotations

import numpy as np

from hdtf3d.perception.config import CropConfig
from hdtf3d.perception.roi import RotatedRect, rect_to_affine, warp
from hdtf3d.types import EncoderCrops, FaceTrack, FrameBatch

#: iBUG-68 point k (0-based) = mean of these MediaPipe mesh points (one, or two averaged)
IBUG68_FROM_MEDIAPIPE: tuple[tuple[int, ...], ...] = (
    # jaw line 0-16
    (127,), (234,), (93,), (132, 58), (58, 172), (136,), (150,), (176,), (152,), (400,), (379,), (365,),
    (397, 288), (361,), (323,), (454,), (356,),
    # brows 17-26
    (70,), (63,), (105,), (66,), (107,), (336,), (296,), (334,), (293,), (300,),
    # nose 27-35
    (168, 6), (197, 195), (5,), (4,), (75,), (97,), (2,), (326,), (305,),
    # eyes 36-47
    (33,), (160,), (158,), (133,), (153,), (144,), (362,), (385,), (387,), (263,), (373,), (380,),
    # outer lips 48-59, inner lips 60-67
    (61,), (39,), (37,), (0,), (267,), (269,), (291,), (321,), (314,), (17,), (84,), (91,),
    (78,), (82,), (13,), (312,), (308,), (317,), (14,), (87,),
)  # fmt: skip
_PAIRS = np.array([(ids[0], ids[-1]) for ids in IBUG68_FROM_MEDIAPIPE], np.int64)  # (68, 2)


def ibug68_from_mediapipe(landmarks: np.ndarray) -> np.ndarray:
    """The 68 iBUG points ``(..., 68, D)`` from MediaPipe points ``(..., >=468, D)`` (see module doc)."""
    return 0.5 * (landmarks[..., _PAIRS[:, 0], :] + landmarks[..., _PAIRS[:, 1], :])


def box_points(landmarks: np.ndarray, config: CropConfig) -> np.ndarray:
    """The points whose box is the crop box: ``(B, 68, 2)`` ("ibug68") or all of ``(B, K, 2)`` ("all")."""
    if config.box_points == "ibug68":
        return ibug68_from_mediapipe(landmarks)
    if config.box_points == "all":
        return landmarks
    raise ValueError(f"CropConfig.box_points must be 'ibug68' or 'all', got {config.box_points!r}")


def crop_rects(landmarks: np.ndarray, config: CropConfig) -> tuple[np.ndarray, np.ndarray]:
    """Crop centres ``(B, 2)`` and sides ``(B,)`` in frame pixels from ``landmarks (B, K, 2)``.

    ``landmarks`` are the box points (:func:`box_points`). Rows with non-finite landmarks give NaN.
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
    centre, side = crop_rects(box_points(track.landmarks.astype(np.float64), config), config)
    for i in range(b):
        if not (track.found[i] and np.isfinite(side[i]) and side[i] > 1.0):
            continue
        rect = RotatedRect(float(centre[i, 0]), float(centre[i, 1]), float(side[i]), float(side[i]), 0.0)
        affine[i] = rect_to_affine(rect, s, s)
        images[i] = warp(frames.images[i], affine[i], s, s, border="zero").astype(np.float32) / 255.0
        valid[i] = True
    return EncoderCrops(images, affine, valid)

"""Rotated square regions of interest and the affine warps between frame and model tensors.

Coordinates follow the schema's pixel convention: continuous, origin at the top-left corner of the
top-left pixel (a pixel centre sits at ``index + 0.5``).  Every affine here maps continuous frame
coordinates to continuous tensor/crop coordinates; ``warp`` converts to OpenCV's pixel-centre
indexing internally.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class RotatedRect:
    """A rectangle in frame pixels: centre, size and rotation (radians, image y down).

    ``rotation`` is the angle of the rectangle's x axis in the image: a point at the rectangle's
    right edge centre is ``centre + (w/2) * (cos r, sin r)``.
    """

    cx: float
    cy: float
    width: float
    height: float
    rotation: float


def rect_from_points(
    points: np.ndarray, start: np.ndarray, end: np.ndarray, scale: float
) -> RotatedRect:
    """MediaPipe's DetectionsToRects + RectTransformation(square_long, scale) for a point set.

    points: (K, 2) frame pixels; the rect centre and size come from their axis-aligned box.
    start, end: (2,) points whose direction fixes the rotation (target angle 0).
    scale: enlargement of the square's side.
    """
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    centre = 0.5 * (lo + hi)
    side = float(np.max(hi - lo)) * scale
    d = end - start
    rotation = float(np.arctan2(d[1], d[0]))
    return RotatedRect(float(centre[0]), float(centre[1]), side, side, rotation)


def rect_to_affine(rect: RotatedRect, out_w: int, out_h: int, flip: bool = False) -> np.ndarray:
    """Affine ``(2, 3)`` float64 mapping frame pixels into an ``out_w x out_h`` tensor of ``rect``.

    flip: mirror the tensor horizontally (MediaPipe's right-eye iris input).
    """
    c, s = np.cos(rect.rotation), np.sin(rect.rotation)
    rot_inv = np.array([[c, s], [-s, c]])  # frame offset -> rect axes
    scale = np.diag([out_w / rect.width, out_h / rect.height])
    lin = scale @ rot_inv
    if flip:
        lin = np.diag([-1.0, 1.0]) @ lin
    offset = np.array([out_w / 2.0, out_h / 2.0]) - lin @ np.array([rect.cx, rect.cy])
    return np.concatenate([lin, offset[:, None]], axis=1)


def letterbox_affine(width: int, height: int, out_size: int) -> np.ndarray:
    """Affine ``(2, 3)`` fitting a whole ``width x height`` frame, centred, into ``out_size``²."""
    side = float(max(width, height))
    return rect_to_affine(RotatedRect(width / 2.0, height / 2.0, side, side, 0.0), out_size, out_size)


def invert_affine(affine: np.ndarray) -> np.ndarray:
    """Inverse of an affine ``(2, 3)`` (or batched ``(B, 2, 3)``)."""
    lin = affine[..., :2]
    inv = np.linalg.inv(lin)
    off = -np.einsum("...ij,...j->...i", inv, affine[..., 2])
    return np.concatenate([inv, off[..., None]], axis=-1)


def apply_affine(points: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """Map points ``(..., K, 2)`` through an affine ``(2, 3)`` (or ``(..., 2, 3)`` batched)."""
    return np.einsum("...ij,...kj->...ki", affine[..., :2], points) + affine[..., None, :, 2]


def affine_scale(affine: np.ndarray) -> float:
    """Isotropic scale factor of a similarity affine ``(2, 3)`` (tensor pixels per frame pixel)."""
    return float(np.sqrt(abs(np.linalg.det(affine[:, :2]))))


def warp(
    image: np.ndarray,
    affine: np.ndarray,
    out_w: int,
    out_h: int,
    border: str = "replicate",
    half_pixel: bool = True,
) -> np.ndarray:
    """Resample ``image (H, W, C)`` into ``(out_h, out_w, C)`` through ``affine`` (bilinear).

    border: "replicate" (edge pixels) or "zero" (black).
    half_pixel: pixel centres at ``index + 0.5`` on both sides (exact for the continuous
    convention).  False reproduces MediaPipe's ImageToTensor (OpenCV warp of the ROI corners onto
    ``0..size``, i.e. coordinates used directly as pixel indices), which the tflite models expect;
    the landmarks decoded through the same affine are then exactly MediaPipe's.
    """
    lin = affine[:, :2]
    offset = affine[:, 2]
    if half_pixel:  # cv2 indexes pixel centres at integers: idx_out = A (idx_in + 0.5) + b - 0.5
        offset = offset + lin @ np.array([0.5, 0.5]) - 0.5
    m = np.concatenate([lin, offset[:, None]], axis=1)
    mode = cv2.BORDER_REPLICATE if border == "replicate" else cv2.BORDER_CONSTANT
    return cv2.warpAffine(image, m, (out_w, out_h), flags=cv2.INTER_LINEAR, borderMode=mode, borderValue=0)

"""Input normalisation shared by export, demo weights and inference (one definition, used everywhere).

The EMOCA encoders take ``(B, 3, 224, 224)`` float32 **RGB in [0, 1]**, NCHW, with no mean/std
normalisation (DECA/EMOCA feed ``image / 255`` straight into the ResNet). Crops are made NHWC by the
perception stage (:class:`hdtf3d.types.EncoderCrops`); :func:`to_model_input` converts them.
"""

from __future__ import annotations

import numpy as np

CROP_SIZE = 224  #: crop side in pixels (both encoders)
INPUT_NAME = "image"  #: ONNX input name of both encoders


def unit_rgb(images: np.ndarray) -> np.ndarray:
    """(B, H, W, 3) uint8 RGB -> (B, H, W, 3) float32 in [0, 1]."""
    if images.dtype != np.uint8:
        raise ValueError(f"expected uint8 images, got {images.dtype}")
    return images.astype(np.float32) / np.float32(255.0)


def to_model_input(images: np.ndarray) -> np.ndarray:
    """(B, 224, 224, 3) float32 RGB in [0, 1] -> (B, 3, 224, 224) C-contiguous float32 for the encoders."""
    if images.ndim != 4 or images.shape[1:] != (CROP_SIZE, CROP_SIZE, 3):
        raise ValueError(f"expected (B, {CROP_SIZE}, {CROP_SIZE}, 3) crops, got {images.shape}")
    if images.dtype != np.float32:
        raise ValueError(f"expected float32 crops in [0, 1], got {images.dtype}")
    return np.ascontiguousarray(images.transpose(0, 3, 1, 2))


def calibration_batch(count: int = 8, seed: int = 0) -> np.ndarray:
    """(count, 224, 224, 3) float32 in [0, 1]: deterministic synthetic inputs (noise, gradients, blobs).

    Used to calibrate demo weights and as the export parity batch; never as data.
    """
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:CROP_SIZE, 0:CROP_SIZE].astype(np.float32) / (CROP_SIZE - 1)
    out = np.empty((count, CROP_SIZE, CROP_SIZE, 3), np.float32)
    for i in range(count):
        kind = i % 3
        if kind == 0:
            out[i] = rng.random((CROP_SIZE, CROP_SIZE, 3), dtype=np.float32)
        elif kind == 1:
            a, b, c = rng.random(3, dtype=np.float32)
            out[i] = np.stack([a * xx + (1 - a) * yy, b * yy, c * (1 - xx)], axis=-1)
        else:
            cx, cy, r = rng.uniform(0.3, 0.7, 3).astype(np.float32)
            blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (0.1 * r))
            out[i] = blob[..., None] * rng.uniform(0.4, 1.0, 3).astype(np.float32)
    return np.clip(out, 0.0, 1.0)

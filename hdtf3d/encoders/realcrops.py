"""Real face crops for calibrating and checking the fast encoder precisions: the bundled demo clip.

``demo/hdtf_RD_Radio34_000.mp4`` (HDTF, CC BY; 200 frames) goes through the pipeline's own decode ->
MediaPipe tracking -> 224x224 crop stages (bundled MediaPipe models, real). Frames alternate between
the two uses so that parity is never measured on the images the int8 model was calibrated on:
even frames calibrate (``calibration_crops``), odd frames check parity (``parity_crops``).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from hdtf3d.checksums import sha256_file
from hdtf3d.errors import AssetError

DEMO_CLIP = Path(__file__).resolve().parents[2] / "demo" / "hdtf_RD_Radio34_000.mp4"
CALIBRATION_COUNT = 64  #: crops used to calibrate the int8 activations
PARITY_COUNT = 32  #: crops compared between a fast precision and fp32


@lru_cache(maxsize=2)
def _clip_crops(clip: Path) -> tuple[np.ndarray, np.ndarray]:
    """(frame indices (M,), crops (M, 224, 224, 3) float32 in [0, 1]) of the frames with a face."""
    from hdtf3d.media.decode import iter_frame_batches
    from hdtf3d.perception.crop import make_encoder_crops
    from hdtf3d.perception.tracker import FaceTracker, PerceptionModels

    if not clip.is_file():
        raise AssetError(
            clip,
            "the demo clip (real face crops for calibration and parity) is missing; "
            "fix: run from a source checkout of hdtf3d, or pass another clip",
        )
    tracker = FaceTracker(PerceptionModels.bundled())
    frames, crops, seen = [], [], 0
    for batch in iter_frame_batches(clip, 32, None, None):
        got = make_encoder_crops(batch, tracker.run(batch))
        ok = np.flatnonzero(np.asarray(got.valid, bool))
        frames.append(ok + seen)
        crops.append(got.images[ok])
        seen += len(batch)
    if not frames or sum(len(f) for f in frames) < 2:
        raise AssetError(clip, "fewer than 2 frames with a tracked face: not usable for calibration")
    return np.concatenate(frames), np.concatenate(crops)


def _pick(clip: Path, parity: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    index, crops = _clip_crops(clip)
    keep = np.flatnonzero(index % 2 == parity)[:count]
    return index[keep], crops[keep]


def calibration_crops(
    clip: Path = DEMO_CLIP, count: int = CALIBRATION_COUNT
) -> tuple[np.ndarray, np.ndarray]:
    """Even frames with a face: (frame indices (n,), crops (n, 224, 224, 3) float32 in [0, 1])."""
    return _pick(Path(clip), 0, count)


def parity_crops(clip: Path = DEMO_CLIP, count: int = PARITY_COUNT) -> tuple[np.ndarray, np.ndarray]:
    """Odd frames with a face: (frame indices (n,), crops (n, 224, 224, 3) float32 in [0, 1])."""
    return _pick(Path(clip), 1, count)


def describe_clip(clip: Path, frames: np.ndarray) -> dict[str, object]:
    """What a calibration/parity record says about its crops (file name, sha256, frame indices)."""
    return {
        "clip": Path(clip).name,
        "clip_sha256": sha256_file(Path(clip)),
        "frames": [int(f) for f in frames],
    }

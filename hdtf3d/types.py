"""Typed batches that flow between stages (numpy arrays with documented shapes).

A stage is a function or a small class holding loaded models, ``run(batch_in) -> batch_out``.
Stages never read files or parse options; ``pipelines/`` does I/O and wiring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrameBatch:
    """Decoded frames.

    images: (B, H, W, 3) uint8 RGB, rotation metadata already applied.
    timestamps_s: (B,) float64 presentation times from the clip start.
    frame_indices: (B,) int64 0-based decode order within the clip.
    """

    images: np.ndarray
    timestamps_s: np.ndarray
    frame_indices: np.ndarray

    def __len__(self) -> int:
        return int(self.images.shape[0])


@dataclass(frozen=True)
class FaceTrack:
    """Perception output for the primary face of each frame of a batch.

    found: (B,) bool, primary face tracked in the frame.
    boxes_xyxy: (B, 4) float32 detection/tracking box, pixels (NaN where not found).
    det_scores: (B,) float32 detector score (NaN where not found).
    num_faces: (B,) int16 faces the detector saw (-1 where it did not run: tracked frame).
    landmarks: (B, 478, 2) float32 full-frame pixels (NaN where not found).
    landmarks_z: (B, 478) float32 relative depth from the mesh model, pixels (NaN where not found).
    confidence: (B,) float32 face-presence score of the mesh model.
    presence_logit: (B,) float32 the mesh's face-presence logit (NaN where not found), or None.
    implausible_reason: (B,) object str: why this frame's face was rejected as not a plausible human
        face (not found) or kept as doubtful (found), '' if neither; or None (nothing checked).
    """

    found: np.ndarray
    boxes_xyxy: np.ndarray
    det_scores: np.ndarray
    num_faces: np.ndarray
    landmarks: np.ndarray
    landmarks_z: np.ndarray
    confidence: np.ndarray
    presence_logit: np.ndarray | None = None
    implausible_reason: np.ndarray | None = None


@dataclass(frozen=True)
class EncoderCrops:
    """Square crops for the EMOCA encoders.

    images: (B, 224, 224, 3) float32 RGB in [0, 1] (see hdtf3d.encoders.preprocess).
    affine: (B, 2, 3) float64 full-frame pixels -> crop pixels.
    valid: (B,) bool crop made from a tracked face.
    """

    images: np.ndarray
    affine: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class FlameCodes:
    """Per-frame encoder outputs (EMOCA-v2 E_c + E_e), shapes (B, K).

    shape (B,100), expression (B,50) from E_e, expression_coarse (B,50) from E_c,
    pose_global (B,3), pose_jaw (B,3), albedo (B,50), light_sh (B,27), cam_weak (B,3) crop space.
    """

    shape: np.ndarray
    expression: np.ndarray
    expression_coarse: np.ndarray
    pose_global: np.ndarray
    pose_jaw: np.ndarray
    albedo: np.ndarray
    light_sh: np.ndarray
    cam_weak: np.ndarray

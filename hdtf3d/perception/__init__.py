"""Perception stage: BlazeFace detection, 478 MediaPipe landmarks (mesh + iris), encoder crops.

Public API: ``FaceTracker(models, config).run(frames) -> FaceTrack``, ``PerceptionModels``,
``make_encoder_crops(frames, track, config) -> EncoderCrops`` and the configs.
"""

from hdtf3d.perception.config import CropConfig, DetectorConfig, PerceptionConfig, PlausibilityConfig
from hdtf3d.perception.crop import make_encoder_crops
from hdtf3d.perception.tracker import FaceTracker, PerceptionModels

__all__ = [
    "CropConfig",
    "DetectorConfig",
    "FaceTracker",
    "PerceptionConfig",
    "PerceptionModels",
    "PlausibilityConfig",
    "make_encoder_crops",
]

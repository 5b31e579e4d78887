"""Fitting stages: rigid camera fit to the 2D landmarks, temporal smoothing, clip identity, and the
whole-clip stage that combines them.

- ``clip_stage.fit_clip(ClipMeasurements, ...) -> FittedClip``: the whole-clip stage (its landmark path
  in ``clip_landmark_path``, the shared tail in ``clip_tail``, the typed input in ``clip_measurements``).

- ``camera.fit_camera`` -> ``CameraTrack`` (schema ``conventions.camera``), ``project_points``,
  ``weak_perspective_full``, ``seed_from_weak_perspective``; ``weights.mediapipe_landmark_weights``.
- ``kalman.rts_smooth`` / ``smooth_rotations`` per parameter group, ``default_group_configs``.
- ``identity.clip_identity``: robust per-clip shape / albedo / light.
"""

from hdtf3d.fitting.camera import (
    CameraTrack,
    fit_camera,
    project_points,
    seed_from_weak_perspective,
    weak_perspective_full,
)
from hdtf3d.fitting.config import CameraConfig, IdentityConfig, KalmanGroupConfig
from hdtf3d.fitting.identity import clip_identity
from hdtf3d.fitting.kalman import (
    SmoothResult,
    default_group_configs,
    rts_smooth,
    smooth_rotations,
    unwrap_axis_angle,
    wrap_axis_angle,
)
from hdtf3d.fitting.weights import mediapipe_landmark_weights

__all__ = [
    "CameraConfig",
    "CameraTrack",
    "IdentityConfig",
    "KalmanGroupConfig",
    "SmoothResult",
    "clip_identity",
    "default_group_configs",
    "fit_camera",
    "mediapipe_landmark_weights",
    "project_points",
    "rts_smooth",
    "seed_from_weak_perspective",
    "smooth_rotations",
    "unwrap_axis_angle",
    "weak_perspective_full",
    "wrap_axis_angle",
]

"""The whole-clip stage: typed per-clip measurements in, a typed :class:`FittedClip` out.

Two paths share one tail (:mod:`hdtf3d.fitting.clip_tail`):

- :func:`encoder_path` (``ExpressionFitConfig.enabled`` False, the paper's pipeline): the encoders'
  expression and jaw smoothed, the clip shape their median, a rigid camera fitted to the 2D landmarks
  with that geometry, then smoothed.
- :func:`landmark_path` (default): expression, jaw, eyes and the clip shape fitted to the landmarks,
  the camera smoothed and the geometry re-fitted under it (:mod:`hdtf3d.fitting.clip_landmark_path`).

Both run with BLAS at one thread (``hdtf3d.threads.single_thread_blas``): a multi-threaded BLAS call
rounds differently with another thread count (OpenBLAS splits a matmul's blocks, and a 300 x 300 LAPACK
solve, by threads), and the clip shape, the stored float64 metadata and the fitted columns must not
depend on the thread budget (cores // workers). Parameters only, never pixels: memory O(frames x params).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from hdtf3d import threads
from hdtf3d.face_model.flame import FaceModel
from hdtf3d.face_model.landmarks import LandmarkEmbedding, vertices_to_landmarks
from hdtf3d.face_model.loaded import FaceAssets
from hdtf3d.fitting.camera import fit_camera
from hdtf3d.fitting.clip_landmark_path import (
    landmark_stage,
    model_points,
    prior_mode,
    priors,
    smooth,
    stored_camera,
)
from hdtf3d.fitting.clip_measurements import ClipMeasurements
from hdtf3d.fitting.clip_tail import FittedClip, PathResult, finish_clip
from hdtf3d.fitting.config import CameraConfig, ExpressionFitConfig, IdentityConfig, KalmanGroupConfig
from hdtf3d.fitting.identity import clip_identity
from hdtf3d.fitting.kalman import SmoothResult, default_group_configs, rts_smooth, smooth_rotations
from hdtf3d.fitting.projection import focal_from_fov, seed_from_weak_perspective
from hdtf3d.fitting.weights import mediapipe_landmark_weights
from hdtf3d.stage_timer import StageTimer

#: what the measurements' encoder outputs are: not run (NaN, their columns null), demo weights (no
#: information: the landmark fit's priors pull towards zero), real weights (the priors may use them)
EncoderOutputs = Literal["none", "demo", "real"]
#: face-model forward is chunked to bound memory on long clips
FORWARD_CHUNK = 512


@dataclass(frozen=True)
class ClipFitConfig:
    """The configs the whole-clip stage uses (each one part of ``TrackConfig``, hashed there).

    camera: the rigid camera fit; smoothing: RTS smoother per group (``default_group_configs``);
    expression_fit: the landmark fit (``enabled`` False: the encoder path); min_presence: landmark
    confidence below which a tracked frame is ``low_confidence`` (the tracker's threshold, 0.5);
    identity: the clip shape / albedo / light medians (``hdtf3d.fitting.identity.clip_identity``).
    """

    camera: CameraConfig = field(default_factory=CameraConfig)
    smoothing: dict[str, KalmanGroupConfig] = field(default_factory=default_group_configs)
    expression_fit: ExpressionFitConfig = field(default_factory=ExpressionFitConfig)
    min_presence: float = 0.5
    identity: IdentityConfig = field(default_factory=IdentityConfig)


@dataclass(frozen=True)
class PathInputs:
    """What either path gets: the clip's measurements, image size (width, height) px, the face model,
    the stage's config, what the encoder outputs are, and the encoders' expression and jaw smoothed
    (``SmoothResult`` each, (N, D): the landmark path's "encoder" priors, the encoder path's values)."""

    meas: ClipMeasurements
    image_size: tuple[int, int]
    face: FaceAssets
    config: ClipFitConfig
    encoder_outputs: EncoderOutputs
    smoothed: tuple[SmoothResult, SmoothResult]


def fit_clip(
    meas: ClipMeasurements,
    image_size: tuple[int, int],
    face: FaceAssets,
    config: ClipFitConfig,
    encoder_outputs: EncoderOutputs,
    timer: StageTimer | None = None,
) -> FittedClip:
    """Fit and smooth one clip (``image_size`` (width, height) px) on the path ``config`` selects."""
    if encoder_outputs == "none" and not config.expression_fit.enabled:
        raise ValueError("with the encoders off the landmark fit must be on (nothing else gives psi)")
    timer = timer or StageTimer()
    path = landmark_path if config.expression_fit.enabled else encoder_path
    with threads.single_thread_blas():
        with timer("smooth"):
            ts, sm, found = meas.timestamp_s, config.smoothing, meas.face_found
            smoothed = (
                rts_smooth(meas.codes.expression, found, sm["expression"], timestamps_s=ts),
                rts_smooth(meas.codes.pose_jaw, found, sm["jaw"], timestamps_s=ts),
            )
            expression_coarse = smooth(meas.codes.expression_coarse, found, sm["expression"], ts)
        result = path(PathInputs(meas, image_size, face, config, encoder_outputs, smoothed), timer)
        return finish_clip(
            meas,
            result,
            expression_coarse,
            face,
            config.min_presence,
            config.identity,
            encoder_outputs,
            timer,
        )


def _seed(
    meas: ClipMeasurements, image_size: tuple[int, int], camera: CameraConfig
) -> tuple[np.ndarray, float]:
    """Per-frame translation seeds (N, 3) from the encoders' weak-perspective camera (NaN where it or
    the crop is missing) and the focal (px) of ``camera.fov_deg``."""
    n = meas.num_frames
    pp = np.asarray(camera.principal_point or (image_size[0] / 2, image_size[1] / 2), np.float64)
    focal = focal_from_fov(camera.fov_deg, image_size[0])
    seed = np.full((n, 3), np.nan)
    cam_weak = meas.codes.cam_weak
    seeded = meas.face_found & np.isfinite(cam_weak).all(1) & np.isfinite(meas.crop_affine).all((1, 2))
    seed[seeded] = seed_from_weak_perspective(cam_weak[seeded], meas.crop_affine[seeded], focal, pp)
    return seed, focal


def landmark_path(x: PathInputs, timer: StageTimer) -> PathResult:
    """Expression, jaw, eyes and shape fitted to the landmarks; the stored camera is the smoothed one
    and its residual is against the stored geometry."""
    meas, image_size, face, config = x.meas, x.image_size, x.face, x.config
    seed, seed_focal = _seed(meas, image_size, config.camera)
    mode = prior_mode(config.expression_fit, x.encoder_outputs == "real")
    prior = priors(meas, mode, x.smoothed[0].mean, x.smoothed[1].mean, config.identity)
    stage = landmark_stage(meas, image_size, face, config.camera, config.smoothing, config.expression_fit,
                           prior, seed, seed_focal, timer)  # fmt: skip
    st = stage.stored
    model_pts = model_points(stage.bases, st.shape, st.expression, st.pose_jaw, st.pose_eye_left,
                             st.pose_eye_right)  # fmt: skip
    emb = face.embedding
    image_pts = meas.landmarks_px[:, emb.landmark_ids].astype(np.float64)
    weights = mediapipe_landmark_weights()[emb.landmark_ids]
    cam = stored_camera(stage, model_pts, image_pts, weights, config.camera.residual_gate)
    no_gate = np.zeros(meas.num_frames, bool)
    prior_of = "the encoders' clip median)" if mode == "encoder" else "zero)"
    return PathResult(
        shape=st.shape, expression=st.expression, jaw=st.pose_jaw, eye_left=st.pose_eye_left,
        eye_right=st.pose_eye_right, rotation=st.cam_rotation, translation=st.cam_translation, camera=cam,
        model_points=model_pts, gated=(no_gate, no_gate, stage.gated_rotation, stage.gated_translation),
        raw_motion=(stage.raw.expression, stage.raw.pose_jaw), info=stage.info,
        shape_method="landmark fit: one shape for the clip (Tikhonov prior towards " + prior_of,
    )  # fmt: skip


def encoder_path(x: PathInputs, timer: StageTimer) -> PathResult:
    """The encoders' smoothed expression and jaw, their clip shape; a rigid camera fitted to the 2D
    landmarks with that geometry, then smoothed. Eye poses zero (EMOCA predicts none)."""
    meas, image_size, face, config = x.meas, x.image_size, x.face, x.config
    seed, seed_focal = _seed(meas, image_size, config.camera)
    expression, jaw = x.smoothed[0].mean, x.smoothed[1].mean
    found, ts, sm = meas.face_found, meas.timestamp_s, config.smoothing
    emb = face.embedding
    with timer("fit"):
        model = face.model(meas.codes.shape.shape[1], meas.codes.expression.shape[1])
        shape = clip_identity(meas.codes.shape, found, config=config.identity)
        model_pts = _model_landmarks(model, face.data.faces, emb, shape, np.nan_to_num(expression),
                                     np.nan_to_num(jaw))  # fmt: skip
        cam = fit_camera(
            model_pts, meas.landmarks_px[:, emb.landmark_ids].astype(np.float64), found,
            mediapipe_landmark_weights()[emb.landmark_ids], image_size, config.camera,
            seed_translation=seed, seed_focal_px=seed_focal,
        )  # fmt: skip
    fit_ok = found & cam.ok
    with timer("smooth"):
        rot = smooth_rotations(
            np.where(fit_ok[:, None], cam.rotation, np.nan), fit_ok, sm["cam_rotation"], ts
        )
        trans = rts_smooth(cam.translation, fit_ok, sm["cam_translation"], timestamps_s=ts)
    zeros = np.zeros((meas.num_frames, 3))
    return PathResult(
        shape=shape, expression=expression, jaw=jaw, eye_left=zeros, eye_right=zeros, rotation=rot.mean,
        translation=trans.mean, camera=cam, model_points=model_pts,
        gated=(x.smoothed[0].gated, x.smoothed[1].gated, rot.gated, trans.gated),
        raw_motion=(meas.codes.expression, meas.codes.pose_jaw),
        info={"expression_source": "encoder", "prior_mean": None},
        shape_method="median over frames with a tracked face",
    )  # fmt: skip


def _model_landmarks(
    model: FaceModel,
    faces: np.ndarray,
    emb: LandmarkEmbedding,
    shape: np.ndarray,
    expression: np.ndarray,
    jaw: np.ndarray,
) -> np.ndarray:
    """Face-model landmarks (N, K, 3) in model space, clip shape + per-frame expression and jaw."""
    n = expression.shape[0]
    out = np.zeros((n, len(emb.landmark_ids), 3), np.float64)
    for s in range(0, n, FORWARD_CHUNK):
        e = slice(s, min(n, s + FORWARD_CHUNK))
        b = e.stop - e.start
        res = model.forward(shape=np.broadcast_to(shape, (b, shape.shape[0])), expression=expression[e],
                            pose_jaw=jaw[e])  # fmt: skip
        out[e] = vertices_to_landmarks(res.vertices, faces, emb)
    return out

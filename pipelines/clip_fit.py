"""Whole-clip stages of `track`: gather per-frame measurements, fit the camera, smooth, summarise.

Everything here works on parameters only (never pixels), so memory is O(frames x params).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hdtf3d import threads
from hdtf3d.encoders.code_layout import COARSE_SPLITS, N_EXPRESSION
from hdtf3d.face_model.flame import FaceModel
from hdtf3d.face_model.landmarks import vertices_to_landmarks
from hdtf3d.face_model.loaded import FaceAssets
from hdtf3d.fitting.camera import fit_camera
from hdtf3d.fitting.identity import clip_identity
from hdtf3d.fitting.kalman import unwrap_axis_angle, wrap_axis_angle
from hdtf3d.fitting.lip_metrics import lip_residual_px, lip_signal
from hdtf3d.fitting.projection import (
    focal_from_fov,
    project_points,
    seed_from_weak_perspective,
    weak_perspective_full,
)
from hdtf3d.fitting.weights import mediapipe_landmark_weights
from hdtf3d.types import EncoderCrops, FaceTrack, FlameCodes, FrameBatch
from pipelines import stage_hook
from pipelines.clip_landmark_fit import (
    LandmarkStage,
    landmark_stage,
    model_points,
    smooth_group,
    stored_camera,
)

if TYPE_CHECKING:
    from pipelines.track import TrackConfig

CODE_FIELDS = (
    "shape",
    "expression",
    "expression_coarse",
    "pose_global",
    "pose_jaw",
    "albedo",
    "light_sh",
    "cam_weak",
)
#: widths of the encoder outputs (EMOCA-v2 / FLAME sizes), for the NaN codes of landmarks-only runs
CODE_WIDTHS = dict(COARSE_SPLITS) | {"expression_coarse": N_EXPRESSION}
#: shard columns that hold encoder outputs: null when the encoders were not run
ENCODER_COLUMNS = (
    "shape", "expression_coarse", "expression_encoder", "pose_jaw_encoder", "pose_global", "albedo",
    "light_sh", "cam_weak",
)  # fmt: skip
#: face-model forward is chunked to bound memory on long clips
FORWARD_CHUNK = 512


@dataclass
class StageTimer:
    """Accumulates wall time per named stage; ``on_stage(name)`` (when set) hears each stage start."""

    seconds: dict[str, float] = field(default_factory=dict)
    on_stage: Callable[[str], None] | None = None

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        stage_hook.enter(stage)  # the dataset run's crash records name the stage a dead worker was in
        if self.on_stage is not None:
            self.on_stage(stage)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t0


@dataclass
class ClipMeasurements:
    """Per-frame perception + encoder outputs of one clip, appended batch by batch."""

    parts: dict[str, list[np.ndarray]] = field(default_factory=dict)
    num_frames: int = 0

    def _add(self, name: str, value: np.ndarray) -> None:
        self.parts.setdefault(name, []).append(np.asarray(value))

    def append(
        self, batch: FrameBatch, track: FaceTrack, crops: EncoderCrops | None, codes: FlameCodes | None
    ) -> None:
        """Add one batch; ``crops``/``codes`` None (encoders off) store NaN crop affines and codes."""
        self._add("timestamps_s", batch.timestamps_s.astype(np.float64))
        self._add("face_found", track.found.astype(bool))
        self._add("boxes_xyxy", track.boxes_xyxy.astype(np.float32))
        self._add("det_scores", track.det_scores.astype(np.float32))
        self._add("num_faces", track.num_faces.astype(np.int16))
        self._add("landmarks", track.landmarks.astype(np.float32))
        self._add("confidence", track.confidence.astype(np.float32))
        b = len(batch)
        self._add(
            "crop_affine",
            crops.affine.astype(np.float64) if crops is not None else np.full((b, 2, 3), np.nan),
        )
        for name in CODE_FIELDS:
            if codes is None:
                self._add(name, np.full((b, CODE_WIDTHS[name]), np.nan, np.float32))
            else:
                self._add(name, np.asarray(getattr(codes, name), dtype=np.float32))
        self.num_frames += len(batch)

    def finish(self) -> dict[str, np.ndarray]:
        """Concatenate into whole-clip arrays, shapes (N, ...)."""
        arrays = {k: np.concatenate(v, axis=0) for k, v in self.parts.items()}
        self.parts = {}
        return arrays


@dataclass(frozen=True)
class FittedClip:
    """Camera fit + smoothed parameters for a clip (columns shaped (N, ...)), identity and stats."""

    columns: dict[str, np.ndarray]
    identity: dict[str, Any]
    stats: dict[str, Any]
    fit_info: dict[str, Any] = field(default_factory=dict)  #: metadata ``expression_fit``
    null_columns: tuple[str, ...] = ()  #: columns stored as nulls (encoder outputs when not run)


def _model_landmarks(
    model: FaceModel, faces: np.ndarray, emb: Any, shape: np.ndarray, expression: np.ndarray, jaw: np.ndarray
) -> np.ndarray:
    """Face-model landmarks (N, K, 3) in model space, clip shape + per-frame expression and jaw."""
    n = expression.shape[0]
    out = np.zeros((n, len(emb.landmark_ids), 3), np.float64)
    for s in range(0, n, FORWARD_CHUNK):
        e = slice(s, min(n, s + FORWARD_CHUNK))
        b = e.stop - e.start
        res = model.forward(
            shape=np.broadcast_to(shape, (b, shape.shape[0])),
            expression=expression[e],
            pose_jaw=jaw[e],
        )
        out[e] = vertices_to_landmarks(res.vertices, faces, emb)
    return out


#: what ``stats.jitter_raw`` measures (``stats.jitter_source``): the same quantity before smoothing
JITTER_FIT = "landmark fit (per frame, before smoothing)"
JITTER_ENCODER = "encoder (E_e, before smoothing)"


def _frame_jitter(values: np.ndarray, valid: np.ndarray) -> float:
    """Mean L2 norm of frame-to-frame change over consecutive valid frames (values (N, D))."""
    pair = valid[1:] & valid[:-1]
    if not pair.any():
        return float("nan")
    d = np.linalg.norm(np.diff(values, axis=0)[pair], axis=1)
    return float(d.mean())


def _defined(values: np.ndarray) -> np.ndarray:
    return np.isfinite(values).all(axis=1)


def fit_and_smooth(
    arrays: dict[str, np.ndarray],
    image_size: tuple[int, int],
    face: FaceAssets,
    config: TrackConfig,
    timer: StageTimer,
    encoders_informative: bool = False,
) -> FittedClip:
    """The whole-clip stage (``_fit_and_smooth``) with BLAS held at one thread throughout
    (``hdtf3d.threads.single_thread_blas``): a multi-threaded BLAS call rounds differently with another
    thread count (OpenBLAS splits a matmul's blocks, and a 300 x 300 LAPACK solve, by threads), and
    the clip shape, the stored float64 metadata (``identity.shape``, ``stats``, ``expression_fit``)
    and the fitted columns must not depend on the thread budget (cores // workers)."""
    with threads.single_thread_blas():
        return _fit_and_smooth(arrays, image_size, face, config, timer, encoders_informative)


def _fit_and_smooth(
    arrays: dict[str, np.ndarray],
    image_size: tuple[int, int],
    face: FaceAssets,
    config: TrackConfig,
    timer: StageTimer,
    encoders_informative: bool = False,
) -> FittedClip:
    """Smooth the encoder's motion parameters; with ``config.landmark_fit.enabled`` fit expression, jaw,
    eyes and the clip shape to the landmarks and smooth them (pipelines.clip_landmark_fit); then fit
    the perspective camera against the 2D landmarks with that (smoothed) geometry, and smooth the
    camera: the stored camera and stored geometry agree. ``encoders_informative``: the encoder
    outputs carry information (real weights), so the fit's priors may use them."""
    found = arrays["face_found"]
    n = found.shape[0]
    ts = arrays["timestamps_s"]
    sm = config.smoothing
    with timer("smooth"):
        expression, gated_e = smooth_group(arrays["expression"], found, sm["expression"], ts)
        expression_c, _ = smooth_group(arrays["expression_coarse"], found, sm["expression"], ts)
        jaw, gated_j = smooth_group(arrays["pose_jaw"], found, sm["jaw"], ts)

    data, emb = face.data, face.embedding
    image_pts = arrays["landmarks"][:, emb.landmark_ids].astype(np.float64)
    weights = mediapipe_landmark_weights()[emb.landmark_ids]
    pp = np.asarray(config.camera.principal_point or (image_size[0] / 2, image_size[1] / 2), np.float64)
    seed_focal = focal_from_fov(config.camera.fov_deg, image_size[0])
    seed = np.full((n, 3), np.nan)
    seeded = found & np.isfinite(arrays["cam_weak"]).all(1) & np.isfinite(arrays["crop_affine"]).all((1, 2))
    seed[seeded] = seed_from_weak_perspective(
        arrays["cam_weak"][seeded], arrays["crop_affine"][seeded], seed_focal, pp
    )
    stage: LandmarkStage | None = None
    if config.landmark_fit.enabled:
        stage = landmark_stage(arrays, image_size, face, config, encoders_informative, expression, jaw,
                               seed, seed_focal, timer)  # fmt: skip
        identity_shape = stage.stored.shape
        expression, jaw = stage.stored.expression, stage.stored.pose_jaw
        gated_e, gated_j = np.zeros(n, bool), np.zeros(n, bool)
        model_pts = model_points(stage.bases, identity_shape, expression, jaw, stage.stored.pose_eye_left,
                                 stage.stored.pose_eye_right)  # fmt: skip
        cam = stored_camera(stage, model_pts, image_pts, weights, config)
    else:
        with timer("fit"):
            model = face.model(arrays["shape"].shape[1], arrays["expression"].shape[1])
            identity_shape = clip_identity(arrays["shape"], found)
            model_pts = _model_landmarks(
                model, data.faces, emb, identity_shape, np.nan_to_num(expression), np.nan_to_num(jaw)
            )
            cam = fit_camera(
                model_pts, image_pts, found, weights, image_size, config.camera,
                seed_translation=seed, seed_focal_px=seed_focal,
            )  # fmt: skip
    fit_ok = found & cam.ok

    if stage is not None:
        rotation, translation = stage.stored.cam_rotation, stage.stored.cam_translation
        gated_r, gated_t = stage.gated_rotation, stage.gated_translation
    else:
        with timer("smooth"):
            rot_meas = unwrap_axis_angle(np.where(fit_ok[:, None], cam.rotation, np.nan))
            rotation, gated_r = smooth_group(rot_meas, fit_ok, sm["cam_rotation"], ts)
            rotation = wrap_axis_angle(rotation)
            translation, gated_t = smooth_group(cam.translation, fit_ok, sm["cam_translation"], ts)

    camera_defined = _defined(rotation) & _defined(translation)
    # a frame without a face is usable (interpolated) only when every smoothed group bridged it
    interpolated = ~found & _defined(expression) & _defined(jaw) & camera_defined
    gated = gated_e | gated_j | gated_r | gated_t
    low_conf = found & (gated | ~cam.ok | (arrays["confidence"] < config.perception.min_presence))
    posed = found | interpolated
    zeros3 = np.where(posed[:, None], np.zeros((n, 3)), np.nan)  # EMOCA predicts no neck/eye pose
    eye_l = zeros3 if stage is None else np.where(posed[:, None], stage.stored.pose_eye_left, np.nan)
    eye_r = zeros3 if stage is None else np.where(posed[:, None], stage.stored.pose_eye_right, np.nan)
    cam_rows = camera_defined & posed
    cam_weak_full = np.full((n, 3), np.nan)
    if cam_rows.any():
        cam_weak_full[cam_rows] = weak_perspective_full(
            rotation[cam_rows], translation[cam_rows], cam.focal_px, cam.principal_point,
            model_points=model_pts[cam_rows],
        )  # fmt: skip
    columns = {
        "expression": expression,
        "expression_coarse": expression_c,
        "expression_encoder": arrays["expression"],
        "pose_jaw_encoder": arrays["pose_jaw"],
        "pose_jaw": jaw,
        "pose_neck": zeros3,
        "pose_eye_left": eye_l,
        "pose_eye_right": eye_r,
        "cam_rotation": np.where(cam_rows[:, None], rotation, np.nan),
        "cam_translation": np.where(cam_rows[:, None], translation, np.nan),
        "cam_weak_full": cam_weak_full,
        "focal_px": np.where(cam_rows, cam.focal_px, np.nan),
        "principal_point_px": np.where(
            cam_rows[:, None], np.asarray(cam.principal_point, np.float64), np.nan
        ),
        "reprojection_px": np.where(found, cam.residual_px, np.nan),
        "fit_ok": fit_ok,
        "interpolated": interpolated,
        "low_confidence": low_conf,
    }
    ok_res = cam.residual_px[fit_ok]
    raw = (arrays["expression"], arrays["pose_jaw"])
    if stage is not None:
        raw = (stage.raw.expression, stage.raw.pose_jaw)
    motion = np.concatenate(raw, axis=1)
    motion_s = np.concatenate([expression, jaw], axis=1)
    stats = {
        "frames": int(n),
        "face_found_ratio": float(found.mean()),
        "fit_ok_ratio": float(fit_ok.mean()),
        "interpolated_frames": int(interpolated.sum()),
        "low_confidence_frames": int(low_conf.sum()),
        "gated_frames": {"expression": int(gated_e.sum()), "jaw": int(gated_j.sum()),
                         "cam_rotation": int(gated_r.sum()), "cam_translation": int(gated_t.sum())},
        "residual_median_px": float(np.median(ok_res)) if ok_res.size else float("nan"),
        "residual_p95_px": float(np.percentile(ok_res, 95)) if ok_res.size else float("nan"),
        "jitter_raw": _frame_jitter(np.nan_to_num(motion), found),
        "jitter_smoothed": _frame_jitter(np.nan_to_num(motion_s), found),
        "jitter_units": "mean L2 norm of frame-to-frame change of [expression, jaw]",
        "jitter_source": JITTER_FIT if stage is not None else JITTER_ENCODER,
        "focal_px": float(cam.focal_px),
        "focal_source": cam.focal_source,
        "max_faces_seen": int(arrays["num_faces"].max(initial=0)),
    }  # fmt: skip
    with timer("fit"):
        lip_px, lip_stats = _lip_figures(arrays, emb, model_pts, columns, cam)
    columns["lip_residual_px"] = lip_px
    stats["lip"] = lip_stats
    shape_method = (
        "landmark fit: one shape for the clip (Tikhonov prior towards "
        + (
            "the encoders' clip median)"
            if stage is not None and stage.info["prior_mean"] == "encoder"
            else "zero)"
        )
        if stage is not None
        else "median over frames with a tracked face"
    )
    identity = {
        "shape": [float(x) for x in identity_shape],
        "albedo": [float(x) for x in clip_identity(arrays["albedo"], found)] if config.encoders else None,
        "light_sh": [float(x) for x in clip_identity(arrays["light_sh"], found)] if config.encoders else None,
        "method": f"shape: {shape_method}; albedo, light: median over frames with a tracked face; "
        "the trainer uses these clip values",
    }
    info = stage.info if stage is not None else {"expression_source": "encoder", "prior_mean": None}
    nulls = () if config.encoders else ENCODER_COLUMNS
    return FittedClip(columns=columns, identity=identity, stats=stats, fit_info=info, null_columns=nulls)


def _lip_figures(
    arrays: dict[str, np.ndarray], emb: Any, model_pts: np.ndarray, columns: dict[str, np.ndarray], cam: Any
) -> tuple[np.ndarray, dict[str, Any]]:
    """Per-frame ``lip_residual_px`` (N,) and the clip's lip figures (hdtf3d.fitting.lip_metrics) of
    the stored geometry posed by the stored camera."""
    n = model_pts.shape[0]
    ok = columns["fit_ok"] & np.isfinite(columns["cam_rotation"]).all(1)
    proj = np.full((n, model_pts.shape[1], 2), np.nan)
    if ok.any():
        proj[ok] = project_points(model_pts[ok], columns["cam_rotation"][ok], columns["cam_translation"][ok],
                                  cam.focal_px, cam.principal_point)  # fmt: skip
    detected = arrays["landmarks"].astype(np.float64)
    lip = np.where(ok, lip_residual_px(proj, detected, emb.landmark_ids), np.nan)
    boxes = arrays["boxes_xyxy"]
    widths = (boxes[:, 2] - boxes[:, 0])[arrays["face_found"]]
    face_w = float(np.median(widths)) if widths.size else float("nan")
    return lip, lip_signal(proj, detected, emb.landmark_ids, ok, face_w)

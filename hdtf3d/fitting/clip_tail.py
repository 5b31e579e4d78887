"""The shared tail of the whole-clip stage's two paths: stored columns, lip figures, stats, identity.

A path (:mod:`hdtf3d.fitting.clip_stage`) hands over a :class:`PathResult`; :func:`finish_clip` turns it
into the :class:`FittedClip` the shard is written from.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from hdtf3d.face_model.landmarks import LandmarkEmbedding
from hdtf3d.face_model.loaded import FaceAssets
from hdtf3d.fitting.camera import CameraTrack
from hdtf3d.fitting.clip_measurements import ClipMeasurements
from hdtf3d.fitting.config import IdentityConfig
from hdtf3d.fitting.identity import clip_identity
from hdtf3d.fitting.lip_metrics import lip_residual_px, lip_signal
from hdtf3d.fitting.projection import project_points, weak_perspective_full
from hdtf3d.order_stats import median, percentile
from hdtf3d.stage_timer import StageTimer

#: shard columns that hold encoder outputs: null when the encoders were not run
ENCODER_COLUMNS = (
    "shape", "expression_coarse", "expression_encoder", "pose_jaw_encoder", "pose_global", "albedo",
    "light_sh", "cam_weak",
)  # fmt: skip
#: what ``stats.jitter_raw`` measures (``stats.jitter_source``): the same quantity before smoothing
JITTER_FIT = "landmark fit (per frame, before smoothing)"
JITTER_ENCODER = "encoder (E_e, before smoothing)"


@dataclass(frozen=True)
class PathResult:
    """What either path of the stage decided for a clip of N frames (before the shared tail).

    shape: (S,) clip shape; expression (N, E), jaw, eye_left, eye_right (N, 3): per-frame geometry
    (NaN where the smoother has no value); rotation, translation (N, 3): the smoothed camera; camera:
    the stored camera's fit (focal, principal point, residual, ok); model_points (N, K, 3) the
    stored geometry's landmarks; gated: (expression, jaw, cam_rotation, cam_translation) (N,) bool
    frames a smoother gated; raw_motion: (expression, jaw) before smoothing (the jitter figures);
    info: metadata ``expression_fit``; shape_method: how the clip shape was found.
    """

    shape: np.ndarray
    expression: np.ndarray
    jaw: np.ndarray
    eye_left: np.ndarray
    eye_right: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    camera: CameraTrack
    model_points: np.ndarray
    gated: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    raw_motion: tuple[np.ndarray, np.ndarray]
    info: dict[str, Any]
    shape_method: str


@dataclass(frozen=True)
class FittedClip:
    """The stage's output for a clip of N frames; each array field is the shard column of its name.

    expression (N, 50), expression_coarse (N, 50) smoothed; expression_encoder (N, 50) and
    pose_jaw_encoder (N, 3) the encoders' unsmoothed outputs; pose_jaw, pose_neck, pose_eye_left,
    pose_eye_right, cam_rotation, cam_translation (N, 3); cam_weak_full (N, 3); focal_px (N,);
    principal_point_px (N, 2); reprojection_px, lip_residual_px (N,) float; fit_ok, interpolated,
    low_confidence (N,) bool. Metadata: identity (``identity``), stats (``stats``), fit_info
    (``expression_fit``); null_columns: columns stored as nulls (encoder outputs when not run).
    """

    expression: np.ndarray
    expression_coarse: np.ndarray
    expression_encoder: np.ndarray
    pose_jaw_encoder: np.ndarray
    pose_jaw: np.ndarray
    pose_neck: np.ndarray
    pose_eye_left: np.ndarray
    pose_eye_right: np.ndarray
    cam_rotation: np.ndarray
    cam_translation: np.ndarray
    cam_weak_full: np.ndarray
    focal_px: np.ndarray
    principal_point_px: np.ndarray
    reprojection_px: np.ndarray
    fit_ok: np.ndarray
    interpolated: np.ndarray
    low_confidence: np.ndarray
    lip_residual_px: np.ndarray
    identity: dict[str, Any]
    stats: dict[str, Any]
    fit_info: dict[str, Any]
    null_columns: tuple[str, ...] = ()

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """Column name -> array (the fields' own arrays, not copies)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _METADATA}


_METADATA = ("identity", "stats", "fit_info", "null_columns")


def _frame_jitter(values: np.ndarray, valid: np.ndarray) -> float:
    """Mean L2 norm of frame-to-frame change over consecutive valid frames (values (N, D))."""
    pair = valid[1:] & valid[:-1]
    if not pair.any():
        return float("nan")
    d = np.linalg.norm(np.diff(values, axis=0)[pair], axis=1)
    return float(d.mean())


def _defined(values: np.ndarray) -> np.ndarray:
    return np.isfinite(values).all(axis=1)


def finish_clip(
    meas: ClipMeasurements,
    path: PathResult,
    expression_coarse: np.ndarray,
    face: FaceAssets,
    min_presence: float,
    identity: IdentityConfig,
    encoder_outputs: str,
    timer: StageTimer,
) -> FittedClip:
    """Mask the path's values to the frames they hold for, add the lip figures, stats and identity."""
    found, n, cam = meas.face_found, meas.num_frames, path.camera
    fit_ok = found & cam.ok
    camera_defined = _defined(path.rotation) & _defined(path.translation)
    # a frame without a face is usable (interpolated) only when every smoothed group bridged it
    interpolated = ~found & _defined(path.expression) & _defined(path.jaw) & camera_defined
    gated = path.gated[0] | path.gated[1] | path.gated[2] | path.gated[3]
    doubtful = meas.implausible_reason != ""  # kept by the tracker but not a confident human face
    low_conf = found & (gated | ~cam.ok | (meas.landmark_confidence < min_presence) | doubtful)
    posed = found | interpolated
    zeros3 = np.where(posed[:, None], np.zeros((n, 3)), np.nan)  # EMOCA predicts no neck pose
    cam_rows = camera_defined & posed
    cam_weak_full = np.full((n, 3), np.nan)
    if cam_rows.any():
        cam_weak_full[cam_rows] = weak_perspective_full(
            path.rotation[cam_rows], path.translation[cam_rows], cam.focal_px, cam.principal_point,
            model_points=path.model_points[cam_rows],
        )  # fmt: skip
    rotation = np.where(cam_rows[:, None], path.rotation, np.nan)
    translation = np.where(cam_rows[:, None], path.translation, np.nan)
    with timer("fit"):
        lip_px, lip_stats = _lip_figures(meas, face.embedding, path.model_points, fit_ok, rotation,
                                         translation, cam)  # fmt: skip
    stats = _stats(meas, path, fit_ok, interpolated, low_conf)
    stats["lip"] = lip_stats
    encoders_ran = encoder_outputs != "none"
    return FittedClip(
        expression=path.expression, expression_coarse=expression_coarse,
        expression_encoder=meas.codes.expression, pose_jaw_encoder=meas.codes.pose_jaw, pose_jaw=path.jaw,
        pose_neck=zeros3, pose_eye_left=np.where(posed[:, None], path.eye_left, np.nan),
        pose_eye_right=np.where(posed[:, None], path.eye_right, np.nan), cam_rotation=rotation,
        cam_translation=translation, cam_weak_full=cam_weak_full,
        focal_px=np.where(cam_rows, cam.focal_px, np.nan),
        principal_point_px=np.where(cam_rows[:, None], np.asarray(cam.principal_point, np.float64), np.nan),
        reprojection_px=np.where(found, cam.residual_px, np.nan), fit_ok=fit_ok, interpolated=interpolated,
        low_confidence=low_conf, lip_residual_px=lip_px,
        identity=_identity(meas, path, encoders_ran, identity), stats=stats, fit_info=path.info,
        null_columns=() if encoders_ran else ENCODER_COLUMNS,
    )  # fmt: skip


def _stats(
    meas: ClipMeasurements,
    path: PathResult,
    fit_ok: np.ndarray,
    interpolated: np.ndarray,
    low_conf: np.ndarray,
) -> dict[str, Any]:
    """The shard metadata's ``stats`` (without ``lip``)."""
    found, cam = meas.face_found, path.camera
    ok_res = cam.residual_px[fit_ok]
    motion = np.concatenate(path.raw_motion, axis=1)
    motion_s = np.concatenate([path.expression, path.jaw], axis=1)
    g_e, g_j, g_r, g_t = path.gated
    return {
        "frames": int(meas.num_frames),
        "face_found_ratio": float(found.mean()),
        "fit_ok_ratio": float(fit_ok.mean()),
        "interpolated_frames": int(interpolated.sum()),
        "low_confidence_frames": int(low_conf.sum()),
        "gated_frames": {"expression": int(g_e.sum()), "jaw": int(g_j.sum()), "cam_rotation": int(g_r.sum()),
                         "cam_translation": int(g_t.sum())},
        "residual_median_px": median(ok_res) if ok_res.size else float("nan"),
        "residual_p95_px": percentile(ok_res, 95) if ok_res.size else float("nan"),
        "jitter_raw": _frame_jitter(np.nan_to_num(motion), found),
        "jitter_smoothed": _frame_jitter(np.nan_to_num(motion_s), found),
        "jitter_units": "mean L2 norm of frame-to-frame change of [expression, jaw]",
        "jitter_source": JITTER_FIT if path.info["expression_source"] != "encoder" else JITTER_ENCODER,
        "focal_px": float(cam.focal_px),
        "focal_source": cam.focal_source,
        "max_faces_seen": int(meas.num_faces.max(initial=0)),
        "plausibility": plausibility_stats(meas.face_found, meas.implausible_reason),
    }  # fmt: skip


def plausibility_stats(face_found: np.ndarray, reasons: np.ndarray) -> dict[str, dict[str, int]]:
    """Footer ``stats.plausibility``: frames per reason, ``rejected`` (no face stored: not a plausible
    human face) and ``low_confidence`` (kept as doubtful). face_found (N,) bool, reasons (N,) str."""
    out: dict[str, dict[str, int]] = {"rejected": {}, "low_confidence": {}}
    for key, rows in (("rejected", ~face_found), ("low_confidence", face_found)):
        names, counts = np.unique(reasons[rows & (reasons != "")].astype(str), return_counts=True)
        out[key] = {str(n): int(c) for n, c in zip(names, counts, strict=True)}
    return out


def _identity(
    meas: ClipMeasurements, path: PathResult, encoders_ran: bool, config: IdentityConfig
) -> dict[str, Any]:
    """The shard metadata's ``identity``: clip shape, albedo and light (None without the encoders)."""
    found = meas.face_found
    return {
        "shape": [float(x) for x in path.shape],
        "albedo": [float(x) for x in clip_identity(meas.codes.albedo, found, config=config)]
        if encoders_ran
        else None,
        "light_sh": [float(x) for x in clip_identity(meas.codes.light_sh, found, config=config)]
        if encoders_ran
        else None,
        "method": f"shape: {path.shape_method}; albedo, light: median over frames with a tracked face; "
        "the trainer uses these clip values",
    }


def _lip_figures(
    meas: ClipMeasurements,
    emb: LandmarkEmbedding,
    model_pts: np.ndarray,
    fit_ok: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    cam: CameraTrack,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Per-frame ``lip_residual_px`` (N,) and the clip's lip figures (hdtf3d.fitting.lip_metrics) of
    the stored geometry posed by the stored camera (``rotation``/``translation`` (N, 3), NaN where none)."""
    n = model_pts.shape[0]
    ok = fit_ok & np.isfinite(rotation).all(1)
    proj = np.full((n, model_pts.shape[1], 2), np.nan)
    if ok.any():
        proj[ok] = project_points(
            model_pts[ok], rotation[ok], translation[ok], cam.focal_px, cam.principal_point
        )
    detected = meas.landmarks_px.astype(np.float64)
    lip = np.where(ok, lip_residual_px(proj, detected, emb.landmark_ids), np.nan)
    boxes = meas.det_box_xyxy
    widths = (boxes[:, 2] - boxes[:, 0])[meas.face_found]
    face_w = median(widths) if widths.size else float("nan")
    return lip, lip_signal(proj, detected, emb.landmark_ids, ok, face_w)

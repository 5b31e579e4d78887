"""Family ``fitting``: camera fit ms/frame on the demo clip's landmarks, RTS smoother on 10k x 300."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from benchmarks.common import FamilyResult, goal_row, per_frame_ms, timed
from benchmarks.workbench import Workbench
from hdtf3d.face_model.flame import FaceModel, load_face_model
from hdtf3d.face_model.landmarks import load_mediapipe_embedding, vertices_to_landmarks
from hdtf3d.fitting.camera import fit_camera
from hdtf3d.fitting.config import CameraConfig
from hdtf3d.fitting.kalman import default_group_configs, rts_smooth
from hdtf3d.fitting.weights import mediapipe_landmark_weights


def fit_inputs(bench: Workbench) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    """The camera fit's inputs for the demo clip, as ``track`` builds them.

    Returns model_points (N, K, 3) (median shape, per-frame expression and jaw of the encoders),
    image_points (N, K, 2), valid (N,), weights (K,), image_size (w, h).
    """
    seen = bench.perceived("512")
    codes = bench.encoded("512").codes
    data = load_face_model(bench.assets.path("face_model"))
    emb = load_mediapipe_embedding(bench.assets.path("mediapipe_embedding"))
    model = FaceModel(data, n_shape=codes.shape.shape[1], n_expr=codes.expression.shape[1])
    found = seen.track.found
    n = len(found)
    shape = np.nanmedian(codes.shape[found], axis=0) if found.any() else np.zeros(codes.shape.shape[1])
    out = model.forward(
        shape=np.broadcast_to(shape, (n, shape.shape[0])),
        expression=np.nan_to_num(codes.expression).astype(np.float64),
        pose_jaw=np.nan_to_num(codes.pose_jaw).astype(np.float64),
    )
    model_points = vertices_to_landmarks(out.vertices, data.faces, emb)
    image_points = seen.track.landmarks[:, emb.landmark_ids].astype(np.float64)
    weights = mediapipe_landmark_weights()[emb.landmark_ids]
    return model_points, image_points, found, weights, seen.image_size


def synthetic_series(frames: int, dims: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random-walk signal plus noise ``(frames, dims)`` with 2 % dropped frames, and its valid mask."""
    rng = np.random.default_rng(seed)
    z = np.cumsum(rng.normal(0.0, 0.02, (frames, dims)), axis=0) + rng.normal(0.0, 0.2, (frames, dims))
    valid = rng.random(frames) > 0.02
    return z, valid


def _median_time(fn: object, repeats: int) -> float:
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def run(bench: Workbench) -> FamilyResult:
    """Camera fit (estimated focal and fixed FOV) ms/frame and RTS smoother seconds."""
    s = bench.settings
    res = FamilyResult("fitting", "5. camera fit + RTS smoother")
    model_pts, image_pts, valid, weights, size = fit_inputs(bench)
    n = int(valid.sum())
    config = CameraConfig()
    cam, t_est = timed(fit_camera, model_pts, image_pts, valid, weights, size, config)
    _, t_fov = timed(
        fit_camera, model_pts, image_pts, valid, weights, size, replace(config, focal_mode="fov")
    )
    res.rows.append(
        goal_row("camera fit, fixed FOV (per-frame pose only)", per_frame_ms(t_fov, n), "ms/frame", "<=", 1.0)
    )
    res.rows.append(
        goal_row("camera fit, focal estimated over the clip", per_frame_ms(t_est, n), "ms/frame", "<=", 1.0)
    )
    z, ok = synthetic_series(s.rts_frames, s.rts_dims)
    cfg = default_group_configs()["expression"]
    t_rts = _median_time(lambda: rts_smooth(z, ok, cfg), s.repeats)
    res.rows.append(
        goal_row(f"RTS smoother {s.rts_frames} frames x {s.rts_dims} dims", t_rts, "s", "<=", 0.1)
    )
    res.details = {
        "fit_frames": n,
        "fit_estimate_s": t_est,
        "fit_fov_s": t_fov,
        "fit_ok_ratio": float(np.mean(cam.ok[valid])) if n else float("nan"),
        "residual_median_px": float(np.nanmedian(cam.residual_px)) if n else float("nan"),
        "focal_px": cam.focal_px,
        "rts_s": t_rts,
        "rts_repeats": s.repeats,
    }
    res.notes.append(
        f"camera fit on the demo clip's {n} tracked frames (batched numpy LM, pycolmap RANSAC "
        f"for recovery; the estimated-focal run adds "
        f"the clip's focal estimate over {config.focal_frames} frames, amortised over the clip)"
    )
    res.notes.append(
        "RTS input: random walk + noise, 2 % frames dropped, expression-group noise defaults; "
        f"median of {s.repeats} runs"
    )
    return res

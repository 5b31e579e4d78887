"""Camera fit recovery on synthetic sequences with a known camera (see conftest.make_sequence)."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hdtf3d.fitting.camera import (
    fit_camera,
    project_points,
    seed_from_weak_perspective,
    weak_perspective_full,
)
from hdtf3d.fitting.config import CameraConfig, KalmanGroupConfig
from hdtf3d.fitting.kalman import cv_process_std, rts_smooth, smooth_rotations
from hdtf3d.fitting.weights import FACE_OVAL_IDS, IRIS_IDS, mediapipe_landmark_weights

WIDTH, HEIGHT, FOCAL = 1280, 720, 1000.0  # the synthetic camera of conftest.make_sequence
PP = np.array([WIDTH / 2, HEIGHT / 2])
TRUE_FOV = math.degrees(2 * math.atan(WIDTH / 2 / FOCAL))


if TYPE_CHECKING:
    from collections.abc import Callable

    from tests.fitting.conftest import Sequence


def _errors(track_rot: np.ndarray, track_t: np.ndarray, seq: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error (deg) and translation error relative to depth, per frame."""
    rot = (Rotation.from_rotvec(track_rot) * Rotation.from_rotvec(seq.rotation).inv()).magnitude()
    rel = np.linalg.norm(track_t - seq.translation, axis=1) / seq.translation[:, 2]
    return np.degrees(rot), rel


def _fit(seq: Sequence, uv: np.ndarray, valid: np.ndarray, config: CameraConfig, **kw: np.ndarray):  # type: ignore[no-untyped-def]
    start = time.perf_counter()
    track = fit_camera(seq.model, uv, valid, mediapipe_landmark_weights(), (WIDTH, HEIGHT), config, **kw)
    return track, (time.perf_counter() - start) / len(uv) * 1e3


def test_projection_convention_frontal_face(sequence: Sequence) -> None:
    """Zero rotation = frontal face: model y-up lands higher in the image (smaller v), x to the right."""
    pts = np.array([[[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.05, 0.0]]])
    uv = project_points(pts, np.zeros((1, 3)), np.array([[0.0, 0.0, 0.5]]), FOCAL, PP)[0]
    np.testing.assert_allclose(uv[0], PP)
    assert uv[1, 0] > PP[0] and uv[2, 1] < PP[1]
    np.testing.assert_allclose(uv[1] - uv[0], [FOCAL * 0.1, 0.0])


def test_recovers_pose_with_known_focal_and_residual_matches_noise(sequence: Sequence) -> None:
    sigma = 0.7
    rng = np.random.default_rng(0)
    uv = sequence.uv + rng.normal(scale=sigma, size=sequence.uv.shape)
    track, ms = _fit(sequence, uv, np.ones(len(uv), bool), CameraConfig(focal_mode="fov", fov_deg=TRUE_FOV))
    print(f"fit_camera (fixed focal): {ms:.2f} ms/frame")
    rot_err, t_err = _errors(track.rotation, track.translation, sequence)
    assert track.ok.all()
    assert rot_err.max() < 1.0 and t_err.max() < 0.01, (rot_err.max(), t_err.max())
    expected = sigma * math.sqrt(2.0)  # RMS of the 2D error vector
    assert abs(np.median(track.residual_px) - expected) < 0.3 * expected
    assert np.all(np.linalg.norm(track.rotation, axis=1) <= np.pi)


def test_estimates_focal_within_a_few_percent(sequence: Sequence) -> None:
    rng = np.random.default_rng(1)
    uv = sequence.uv + rng.normal(scale=0.5, size=sequence.uv.shape)
    track, ms = _fit(sequence, uv, np.ones(len(uv), bool), CameraConfig(focal_mode="estimate", fov_deg=30.0))
    print(f"fit_camera (focal estimated): {ms:.2f} ms/frame, focal {track.focal_px:.1f} px (true {FOCAL})")
    assert track.focal_source == "estimated"
    assert abs(track.focal_px - FOCAL) < 0.03 * FOCAL
    rot_err, t_err = _errors(track.rotation, track.translation, sequence)
    assert rot_err.max() < 1.0 and t_err.max() < 0.03


def test_robust_to_outliers_and_dropped_frames(sequence: Sequence) -> None:
    rng = np.random.default_rng(2)
    n, k = sequence.uv.shape[:2]
    uv = sequence.uv + rng.normal(scale=0.5, size=sequence.uv.shape)
    moved = rng.random((n, k)) < 0.05  # 5% of the points moved by 30 px
    angle = rng.uniform(0, 2 * np.pi, size=(n, k))
    uv += moved[..., None] * 30.0 * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    valid = np.ones(n, bool)
    valid[[10, 11, 12, 50, 90]] = False
    uv[~valid] = np.nan  # no landmarks where the face was lost
    uv[30, :40] = np.nan  # a frame with a few landmarks missing
    track, _ = _fit(sequence, uv, valid, CameraConfig(focal_mode="fov", fov_deg=TRUE_FOV))
    assert np.isnan(track.rotation[~valid]).all() and np.isnan(track.residual_px[~valid]).all()
    assert not track.ok[~valid].any() and track.ok[valid].all()
    rot_err, t_err = _errors(track.rotation[valid], track.translation[valid], sequence.subset(valid))
    assert rot_err.max() < 1.0 and t_err.max() < 0.01, (rot_err.max(), t_err.max())


def test_recovers_after_tracking_loss_and_flags_garbage(sequence_factory: Callable[..., Sequence]) -> None:
    seq = sequence_factory(n=40, seed=3)
    uv = seq.uv.copy()
    uv[20:] = uv[20:][:, ::-1]  # scrambled correspondences: no rigid pose explains them
    track, _ = _fit(seq, uv, np.ones(40, bool), CameraConfig(focal_mode="fov", fov_deg=TRUE_FOV))
    assert track.ok[:20].all() and not track.ok[20:].any()
    # tracking loss: the face is lost for 7 frames and comes back turned far away
    rot = seq.rotation.copy()
    rot[25:] = Rotation.from_euler("y", -60, degrees=True).as_rotvec()
    uv = project_points(seq.model, rot, seq.translation, FOCAL, PP)
    valid = np.ones(40, bool)
    valid[18:25] = False
    track, _ = _fit(seq, uv, valid, CameraConfig(focal_mode="fov", fov_deg=TRUE_FOV))
    truth = type(seq)(seq.model, uv, rot, seq.translation, seq.t)
    rot_err, t_err = _errors(track.rotation[valid], track.translation[valid], truth.subset(valid))
    assert track.ok[valid].all() and rot_err.max() < 0.5 and t_err.max() < 0.005


def test_smoothing_the_fitted_camera_halves_its_error(sequence_factory: Callable[..., Sequence]) -> None:
    seq = sequence_factory(n=250, seed=5)
    rng = np.random.default_rng(5)
    uv = seq.uv + rng.normal(scale=3.0, size=seq.uv.shape)  # noisy landmarks -> noisy poses
    track, _ = _fit(seq, uv, np.ones(len(uv), bool), CameraConfig(focal_mode="fov", fov_deg=TRUE_FOV))
    raw_rot, raw_t = _errors(track.rotation, track.translation, seq)
    rot_cfg = KalmanGroupConfig(process_std=cv_process_std(0.005, 0.25), measurement_std=0.005)
    depth_std = float(np.std(track.translation[:, 2] - seq.translation[:, 2]))
    t_cfg = KalmanGroupConfig(process_std=cv_process_std(depth_std, 0.3), measurement_std=depth_std)
    srot = smooth_rotations(track.rotation, track.ok, rot_cfg, seq.t)
    strans = rts_smooth(track.translation, track.ok, t_cfg, seq.t)
    s_rot, s_t = _errors(srot.mean, strans.mean, seq)
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert rms(s_rot) * 2 <= rms(raw_rot), (rms(raw_rot), rms(s_rot))
    assert rms(s_t) * 2 <= rms(raw_t), (rms(raw_t), rms(s_t))


def test_weak_perspective_equivalents(sequence: Sequence) -> None:
    # full-frame weak perspective approximates the perspective projection of the face
    wp = weak_perspective_full(sequence.rotation, sequence.translation, FOCAL, PP, sequence.model)
    rotated = np.einsum("nij,nkj->nki", Rotation.from_rotvec(sequence.rotation).as_matrix(), sequence.model)
    s_wp = wp[:, :1]
    approx = np.stack([wp[:, 1:2] + s_wp * rotated[..., 0], wp[:, 2:3] - s_wp * rotated[..., 1]], -1)
    face_px = np.ptp(sequence.uv[..., 0], axis=1)
    err = np.sqrt(np.mean(np.sum((approx - sequence.uv) ** 2, -1), axis=1))
    assert np.all(err < 0.05 * face_px)  # perspective effects of a face at 0.5-1 m: a few %
    origin = weak_perspective_full(sequence.rotation, sequence.translation, FOCAL, PP)
    np.testing.assert_allclose(origin[:, 0], FOCAL / sequence.translation[:, 2])
    # the encoder's crop camera (DECA convention) through a crop affine seeds the translation
    for theta_deg in (0.0, 7.0):
        lin, affine, cam_weak = _crop_camera(origin, theta_deg, len(sequence.t))
        seed = seed_from_weak_perspective(cam_weak, affine, FOCAL, PP)
        np.testing.assert_allclose(seed, sequence.translation, rtol=1e-9, atol=1e-12)
    # unrotated crop: every model point (x, y) lands where DECA puts it, A @ (u0 + s_full (x, -y))
    lin, affine, cam_weak = _crop_camera(origin, 0.0, len(sequence.t))
    s = cam_weak[:, 0]
    point = np.array([0.03, 0.02])
    normalised = np.column_stack([s * (point[0] + cam_weak[:, 1]), -s * (point[1] + cam_weak[:, 2])])
    deca_crop = 112 * (normalised + 1)
    full = origin[:, 1:] + origin[:, :1] * np.array([point[0], -point[1]])
    np.testing.assert_allclose(deca_crop, full @ lin.T + affine[0, :, 2], atol=1e-9)


def _crop_camera(origin: np.ndarray, theta_deg: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 400 px -> 224 px crop affine (N, 2, 3) rotated by theta and the DECA cam_weak (N, 3) that puts
    the model origin where the full-frame weak camera ``origin (N, 3)`` [s, u0, v0] does."""
    scale, theta = 224 / 400.0, np.radians(theta_deg)
    lin = scale * np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    affine = np.repeat(np.concatenate([lin, [[-150.0], [40.0]]], axis=1)[None], n, axis=0)
    crop_origin = origin[:, 1:] @ lin.T + affine[0, :, 2]
    s = origin[:, 0] * scale / 112.0
    cam_weak = np.column_stack([s, (crop_origin[:, 0] / 112 - 1) / s, (1 - crop_origin[:, 1] / 112) / s])
    return lin, affine, cam_weak


def test_landmark_weights() -> None:
    w = mediapipe_landmark_weights()
    assert w.shape == (478,) and np.all(w[list(IRIS_IDS)] == 0)
    assert np.sum(w == 0.5) == 25 and np.all(w[list(FACE_OVAL_IDS)] >= 0.5)
    assert np.sum(w == 1.0) == 478 - 10 - 25


def test_ransac_recovery_uses_the_schema_convention(sequence: Sequence) -> None:
    """pycolmap's cam_from_world is (F R, t): RANSAC on 40% outliers returns the true pose."""
    from hdtf3d.fitting.pose import PoseSolver
    from hdtf3d.fitting.projection import FLIP

    rng = np.random.default_rng(6)
    uv = sequence.uv[7].copy()
    bad = rng.random(len(uv)) < 0.4
    uv[bad] += rng.uniform(-80, 80, size=(int(bad.sum()), 2))
    pose = PoseSolver((WIDTH, HEIGHT), FOCAL, PP, CameraConfig()).ransac(uv, sequence.model[7])
    assert pose is not None
    rot = Rotation.from_matrix(FLIP @ pose[:, :3])
    err = (rot * Rotation.from_rotvec(sequence.rotation[7]).inv()).magnitude()
    assert np.degrees(err) < 0.5
    np.testing.assert_allclose(pose[:, 3], sequence.translation[7], rtol=0.005)


def test_seed_translation_is_the_last_resort(sequence: Sequence, monkeypatch: pytest.MonkeyPatch) -> None:
    """With the closed-form init and RANSAC both failing, only a seeded frame gets fitted."""
    import hdtf3d.fitting.camera as camera_mod

    def no_init(model: np.ndarray, *args: object) -> tuple[np.ndarray, np.ndarray]:
        b = model.shape[0]
        return np.full((b, 3, 3), np.nan), np.full((b, 3), np.nan)

    monkeypatch.setattr(camera_mod, "affine_init", no_init)
    monkeypatch.setattr(camera_mod.PoseSolver, "ransac", lambda self, p2, p3: None)
    seq = sequence.subset(np.arange(len(sequence.t)) % 10 == 0)  # big pose changes between frames
    seed = seq.translation * 1.05  # a rough guess (5% off)
    seed[1::2] = np.nan
    cfg = CameraConfig(focal_mode="fov", fov_deg=TRUE_FOV)
    track = fit_camera(seq.model, seq.uv, np.ones(len(seq.t), bool), mediapipe_landmark_weights(),
                       (WIDTH, HEIGHT), cfg, seed_translation=seed)
    assert track.ok[0::2].all() and not track.ok[1::2].any() and np.isnan(track.residual_px[1::2]).all()
    rot_err, t_err = _errors(track.rotation[0::2], track.translation[0::2], seq.subset(slice(0, None, 2)))
    assert rot_err.max() < 0.1 and t_err.max() < 0.001

"""Landmark fit: the linear landmark bases equal the face model, the normal equations equal J^T W J,
and a synthetic clip with known shape, expression, jaw, eyes and camera is recovered."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hdtf3d import threads
from hdtf3d.assets.registry import resolve_assets
from hdtf3d.face_model import lbs
from hdtf3d.face_model.flame import FaceModel
from hdtf3d.face_model.landmarks import LandmarkEmbedding, vertices_to_landmarks
from hdtf3d.face_model.loaded import FaceAssets, load_face_assets
from hdtf3d.fitting import landmark_jacobian as lj
from hdtf3d.fitting import landmark_problem as lp
from hdtf3d.fitting.clip_stage import ClipFitConfig, fit_clip
from hdtf3d.fitting.config import CameraConfig
from hdtf3d.fitting.landmark_basis import (
    apply_shape,
    group_order,
    grouped_basis,
    joint_rotations,
    landmark_bases,
    landmarks,
    permuted,
    shared_landmark_bases,
)
from hdtf3d.fitting.landmark_lm import refine_frames
from hdtf3d.fitting.lip_metrics import INNER_LIP
from hdtf3d.fitting.projection import project_points
from tests.fitting.conftest import measurements_of


@pytest.fixture(scope="module")
def face() -> FaceAssets:
    assets = resolve_assets()
    return load_face_assets(assets.path("face_model"), assets.path("mediapipe_embedding"))


def _flame_like(face: FaceAssets) -> tuple[object, LandmarkEmbedding]:
    """The demo model with random pose correctives, a 105-point barycentric embedding (FLAME-like) and
    skinning weights spread over several joints around the mouth (landmark groups moved by the jaw
    and an eye, or by all three)."""
    rng = np.random.default_rng(1)
    weights = face.data.lbs_weights.copy()
    mouth = [0, 13, 14, 17, 37, 39, 40, 61, 78, 80, 81, 82, 84, 87, 88, 91, 95, 146, 178, 181, 185, 191]
    weights[mouth, 3] += 0.2
    weights[mouth[::2], 4] += 0.1
    weights /= weights.sum(1, keepdims=True)
    data = dataclasses.replace(face.data, posedirs=rng.normal(0, 1e-2, face.data.posedirs.shape),
                               lbs_weights=weights)  # fmt: skip
    ids = np.sort(rng.choice(468, 105, replace=False))
    emb = LandmarkEmbedding(face.embedding.face_idx[ids], rng.dirichlet([1, 1, 1], 105), ids)
    return data, emb


@pytest.mark.parametrize("kind", ["demo", "flame_like"])
def test_landmark_bases_equal_the_face_model(face: FaceAssets, kind: str) -> None:
    data, emb = (face.data, face.embedding) if kind == "demo" else _flame_like(face)
    rng = np.random.default_rng(0)
    n = 4
    beta, psi = rng.normal(0, 1, 100), rng.normal(0, 1, (n, 50))
    jaw, eye_l, eye_r = (rng.normal(0, 0.2, (n, 3)) for _ in range(3))
    out = FaceModel(data, 100, 50).forward(shape=np.tile(beta, (n, 1)), expression=psi, pose_jaw=jaw,
                                           pose_eye_left=eye_l, pose_eye_right=eye_r)  # fmt: skip
    ref = vertices_to_landmarks(out.vertices, data.faces, emb)
    fb = apply_shape(landmark_bases(data, emb, 100, 50), beta)
    got = landmarks(fb, psi, joint_rotations(jaw, eye_l, eye_r))
    assert np.abs(got - ref).max() < 1e-12


def test_shared_landmark_bases_are_made_once_per_model_and_read_only(face: FaceAssets) -> None:
    data, emb = face.data, face.embedding
    bases = shared_landmark_bases(data, emb, 100, 50)
    assert shared_landmark_bases(data, emb, 100, 50) is bases  # a second clip's fit reuses them
    fresh = landmark_bases(data, emb, 100, 50)
    pairs = (bases.lbar, fresh.lbar), (bases.q, fresh.q), (bases.pl, fresh.pl), (bases.pm, fresh.pm)
    for got, want in pairs:
        assert (got is None and want is None) or (np.array_equal(got, want) and not got.flags.writeable)
    ordered = bases.group_ordered[1]
    groups = (*bases.expression_groups, *bases.shape_groups)
    groups += (*ordered.expression_groups, *ordered.shape_groups)
    shared = [*bases.rows, ordered.lbar, ordered.q, *ordered.rows, bases.group_ordered[0]]
    shared += [a for g in groups for a in (g.ids, g.stack, g.stack32)]
    assert not any(a.flags.writeable for a in shared)  # what every clip's fit reads: a write raises
    with pytest.raises(ValueError, match="read-only"):
        ordered.lbar[0, 0, 0] = 1.0
    assert shared_landmark_bases(data, emb, 100, 40) is not bases  # other sizes: other bases
    other_data, other_emb = _flame_like(face)
    other = shared_landmark_bases(other_data, other_emb, 100, 50)
    assert other is not bases  # another model
    assert shared_landmark_bases(other_data, other_emb, 100, 50) is other
    assert shared_landmark_bases(data, emb, 100, 50) is not bases  # the two made since pushed it out


def test_landmark_bases_do_not_depend_on_the_blas_thread_count(face: FaceAssets) -> None:
    """The track makes them outside the fit's single_thread_blas (while the first batch is perceived)."""
    before = threads.current()
    try:
        threads.apply(threads.ThreadBudget(intra_op=2))
        many = landmark_bases(face.data, face.embedding, 100, 50)
        with threads.single_thread_blas():
            one = landmark_bases(face.data, face.embedding, 100, 50)
    finally:
        threads.apply(before)
    for a, b in ((many.lbar, one.lbar), (many.q, one.q), (many.pl, one.pl), (many.pm, one.pm)):
        assert (a is None and b is None) or np.array_equal(a, b)


def _reference_jacobians(
    pb: lp.Problem, st: lp.FrameState, shape_dirs: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Oracle, written the slow obvious way: the model-space derivatives of every landmark (N, 3, K, C)
    (the joints' by central differences) chained through the projection. Returns jac (N, 2K, D)
    (step order), jac_shape (N, 2K, S), IRLS weights (N, 2K), residuals (N, 2K)."""
    fb = pb.fb
    _, p, r = lp.project(pb, st)
    n, k = pb.w.shape
    e = st.psi.shape[1]

    def image_rows(full: np.ndarray) -> np.ndarray:
        z = p[..., 2]
        zc = full[:, 2]
        row_u = (pb.focal / z)[..., None] * (full[:, 0] - (p[..., 0] / z)[..., None] * zc)
        row_v = (pb.focal / z)[..., None] * (full[:, 1] - (p[..., 1] / z)[..., None] * zc)
        return np.stack([row_u, row_v], axis=2).reshape(n, 2 * k, -1)

    def linear_basis(rest: np.ndarray, per_joint: np.ndarray) -> np.ndarray:  # (K, 3, C), (3, K, 3, C)
        out = np.broadcast_to(np.moveaxis(rest, 1, 0), (n, 3, k, rest.shape[-1])).copy()
        for i, idx in enumerate(fb.rows):
            out[:, :, idx] += np.einsum("nxy,kyc->nxkc", st.rot[:, i] - np.eye(3), per_joint[i, idx])
        return out

    loc = np.zeros((n, 3, k, e + 9))
    loc[..., :e] = linear_basis(fb.le, fb.qe)
    step = 1e-5  # joints (pose correctives included): central differences of the posed landmarks
    for i in range(3):
        for a in range(3):
            moved = []
            for sign in (1.0, -1.0):
                rot = st.rot.copy()
                rot[:, i] = lbs.rodrigues(np.tile(sign * step * np.eye(3)[a], (n, 1))) @ st.rot[:, i]
                moved.append(landmarks(fb, st.psi, rot))
            loc[..., e + 3 * i + a] = np.moveaxis((moved[0] - moved[1]) / (2 * step), 2, 1)
    y = p - st.t[:, None, :]
    full = np.empty((n, 3, k, 15 + e))
    full[..., :3] = -np.moveaxis(lbs.skew(y), 2, 1)
    full[..., 3:6] = np.eye(3)[None, :, None, :]
    full[..., 6:] = np.einsum("nxy,nykc->nxkc", st.rc, loc)
    shape_full = np.einsum("nxy,nykc->nxkc", st.rc, linear_basis(*shape_dirs))
    s2 = pb.scale[:, None] ** 2
    irls = pb.w / (1.0 + np.sum(r**2, -1) / (s2 * pb.c_mm**2)) / (s2 * np.sum(pb.w, 1, keepdims=True))
    cols = np.r_[0:6, 6 + e : 15 + e, 6 : 6 + e]  # the step order: camera, joints, expression
    return image_rows(full)[..., cols], image_rows(shape_full), np.repeat(irls, 2, axis=1), r.reshape(n, -1)


@pytest.mark.parametrize("kind", ["demo", "flame_like"])
def test_normal_equations_equal_the_jacobian_products(face: FaceAssets, kind: str) -> None:
    data, emb = (face.data, face.embedding) if kind == "demo" else _flame_like(face)
    rng = np.random.default_rng(2)
    bases = landmark_bases(data, emb, 100, 50)
    fb = apply_shape(bases, rng.normal(0, 1, 100))
    n, k = 3, len(emb.landmark_ids)
    st = lp.FrameState(
        lbs.rodrigues(rng.normal(0, 0.2, (n, 3))) @ np.diag([1.0, -1.0, -1.0]),
        np.array([0, 0, 0.6]) + rng.normal(0, 0.01, (n, 3)), rng.normal(0, 1, (n, 50)),
        lbs.rodrigues(rng.normal(0, 0.2, (n, 3, 3))),
    )  # fmt: skip
    pri = lp.Priors(rng.normal(0, 1, (n, 50)), rng.normal(0, 0.1, (n, 3)), 0.1, 5.0, 1.0)
    uv, pp = rng.normal(256, 50, (n, k, 2)), np.array([256.0, 256.0])
    pb = lp.make_problem(fb, uv, rng.uniform(0.5, 2.0, (n, k)), st, 800.0, pp, pri, 3.0)
    h, g = lj.normal_equations(pb, st)
    jac, jac_s, wr, r = _reference_jacobians(pb, st, (bases.lbar[..., 1:101], bases.q[..., 1:101]))
    h_ref = np.einsum("nki,nkj->nij", jac * wr[..., None], jac)
    g_ref = np.einsum("nki,nk->ni", jac, wr * r)
    lp.add_priors(pb, st, h_ref, g_ref)
    assert np.abs(g - g_ref).max() <= 1e-8 * np.abs(g_ref).max()  # the oracle's differences
    assert np.abs(h - h_ref).max() <= 1e-5 * np.abs(h_ref).max()  # products taken in float32
    # the shape columns of the clip-shape step (products in float64 here): all of [J, J_s]^T W [J, J_s]
    shape = grouped_basis(bases.lbar[..., 1:101], bases.q[..., 1:101], bases.rows)
    h2, g2 = lj.system(pb, st, lj.linearise(pb, st), extra=shape, dtype=np.float64)
    both = np.concatenate([jac, jac_s], axis=2)
    h2_ref = np.einsum("nki,nkj->nij", both * wr[..., None], both)
    assert np.abs(h2 - h2_ref).max() <= 1e-8 * np.abs(h2_ref).max()
    assert np.abs(g2 - np.einsum("nki,nk->ni", both, wr * r)).max() <= 1e-8 * np.abs(g_ref).max()
    # the gradient is that of the cost (finite differences, quadratic loss)
    pb = dataclasses.replace(pb, c_mm=1e9)
    _, g = lj.normal_equations(pb, st)
    step = 1e-6
    for i in (0, 4, 10, 60, 63):
        d = np.zeros((n, g.shape[1]))
        d[:, i] = step
        num = (lp.frame_cost(pb, lp.apply_step(st, d)) - lp.frame_cost(pb, lp.apply_step(st, -d))) / (
            4 * step
        )
        assert np.allclose(num, g[:, i], rtol=1e-5, atol=1e-6 * np.abs(g).max())
    # with a fixed camera the camera block is pinned and the rest unchanged
    h, g = lj.normal_equations(pb, st)
    h3, g3 = lj.normal_equations(dataclasses.replace(pb, fixed_camera=True), st)
    assert np.array_equal(h3[:, :6, :6], np.broadcast_to(np.eye(6), (n, 6, 6))) and not g3[:, :6].any()
    assert not h3[:, :6, 6:].any() and np.array_equal(g3[:, 6:], g[:, 6:])
    assert np.allclose(h3[:, 6:, 6:], h[:, 6:, 6:], rtol=0, atol=1e-5 * np.abs(h).max())


def test_fit_does_not_depend_on_landmark_order_or_threads(
    face: FaceAssets, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The fit runs on the landmarks in ``group_order`` and on frame batches in threads: same normal
    equations in any landmark order (to float32 rounding), bit-identical results on 1, 2 or 8 threads
    (the batches depend on the frame count only)."""
    rng = np.random.default_rng(3)
    bases = landmark_bases(face.data, face.embedding, 100, 50)
    n, k = 40, len(face.embedding.landmark_ids)
    st = lp.FrameState(
        lbs.rodrigues(rng.normal(0, 0.1, (n, 3))) @ np.diag([1.0, -1.0, -1.0]),
        np.array([0, 0, 0.6]) + rng.normal(0, 0.01, (n, 3)), rng.normal(0, 0.5, (n, 50)),
        lbs.rodrigues(rng.normal(0, 0.05, (n, 3, 3))),
    )  # fmt: skip
    pri = lp.Priors(np.zeros((n, 50)), np.zeros((n, 3)), 1e-3, 1.0, 0.02)
    uv, w, pp = rng.normal(256, 40, (n, k, 2)), rng.uniform(0.5, 2.0, (n, k)), np.array([256.0, 256.0])

    def pri_for(sub: np.ndarray) -> lp.Priors:
        return lp.Priors(pri.psi0[sub], pri.jaw0[sub], 1e-3, 1.0, 0.02)

    order = group_order(bases.rows, k)
    assert not np.array_equal(order, np.arange(k))
    h, g = lj.normal_equations(
        lp.make_problem(apply_shape(bases, np.zeros(100)), uv, w, st, 800.0, pp, pri, 3.0), st
    )
    fb_p = apply_shape(permuted(bases, order), np.zeros(100))
    h_p, g_p = lj.normal_equations(
        lp.make_problem(fb_p, uv[:, order], w[:, order], st, 800.0, pp, pri, 3.0), st
    )
    assert np.abs(g_p - g).max() <= 1e-12 * np.abs(g).max()
    assert np.abs(h_p - h).max() <= 1e-5 * np.abs(h).max()
    for frames in (40, 10, 17):  # 2 batches of 20; one of 10; 2 batches of 9 + 8 (odd row counts)
        results = []
        for count in (1, 2, 8):  # 8 threads: more than batches
            monkeypatch.setattr(threads, "_current", threads.ThreadBudget(intra_op=count))
            sub = np.arange(frames)
            results.append(refine_frames(fb_p, uv[sub][:, order], w[sub][:, order], st.take(sub), 800.0, pp,
                                         pri_for(sub), 3.0, 2))  # fmt: skip
        for res, cost in results[1:]:
            assert np.array_equal(cost, results[0][1]) and np.array_equal(res.psi, results[0][0].psi)
            assert np.array_equal(res.rc, results[0][0].rc) and np.array_equal(res.rot, results[0][0].rot)


N, SIZE, FOCAL = 90, 512, 1100.0


def test_synthetic_clip_is_recovered(face: FaceAssets) -> None:
    """Known shape, expression, jaw, eyes, camera (focal given); 0.3 px landmark noise; 4 dropped
    frames. Tolerances: inner-lip vertices 0.8 mm median / 1.5 mm p95 in 3-D (after a per-frame
    similarity on the whole face), projected lips 0.5 px median, lip opening r > 0.95, eyes 2 deg."""
    rng = np.random.default_rng(5)
    t = np.arange(N) / 25.0
    beta = rng.normal(0, 0.5, 100) * (np.arange(100) < 30)
    psi = np.zeros((N, 50))
    for c in range(10):
        psi[:, c] = rng.normal(0, 0.6) * np.sin(2 * np.pi * (0.5 + 0.3 * c) * t + rng.uniform(0, 6))
    jaw = np.column_stack([0.08 + 0.08 * np.sin(2 * np.pi * 1.5 * t), np.zeros(N), np.zeros(N)])
    eyes = np.column_stack(
        [0.1 * np.sin(2 * np.pi * 0.4 * t), 0.15 * np.cos(2 * np.pi * 0.3 * t), np.zeros(N)]
    )
    rot = np.column_stack([0.1 * np.sin(t), 0.3 * np.sin(0.7 * t), 0.05 * np.cos(t)])
    trans = np.column_stack([0.01 * np.sin(t), -0.005 * np.ones(N), 0.6 + 0.02 * np.sin(0.5 * t)])
    model = face.model(100, 50)
    verts = model.forward(shape=np.tile(beta, (N, 1)), expression=psi, pose_jaw=jaw, pose_eye_left=eyes,
                          pose_eye_right=eyes).vertices  # fmt: skip
    clean = project_points(verts, rot, trans, FOCAL, np.array([SIZE / 2, SIZE / 2]))
    lm = clean + rng.normal(0, 0.3, clean.shape)
    found = np.ones(N, bool)
    found[[20, 21, 50, 70]] = False
    lm[~found] = np.nan
    lo, hi = clean.min(1), clean.max(1)
    side = (hi - lo).max(1) * 1.25
    affine = np.zeros((N, 2, 3))
    affine[:, 0, 0] = affine[:, 1, 1] = 224.0 / side
    arrays = measurements_of(t, found, lm, affine, lo, hi)
    # the focal is given: with a free shape a monocular clip barely constrains it (perspective vs shape)
    cam = CameraConfig(focal_mode="fov", fov_deg=math.degrees(2 * math.atan(SIZE / 2 / FOCAL)))
    fitted = fit_clip(arrays, (SIZE, SIZE), face, ClipFitConfig(camera=cam), "demo")
    c = fitted.columns
    assert c["fit_ok"][found].all() and c["interpolated"][~found].all()
    shape = np.asarray(fitted.identity["shape"])
    got = model.forward(
        shape=np.tile(shape, (N, 1)), expression=c["expression"], pose_jaw=c["pose_jaw"],
        pose_eye_left=c["pose_eye_left"], pose_eye_right=c["pose_eye_right"],
    ).vertices  # fmt: skip
    lips = list(INNER_LIP)
    # a global offset / size of the mesh trades with the camera (depth, translation): compare the lips
    # after one similarity transform per frame, estimated on the whole face
    aligned = _similarity_align(got[:, :468], verts[:, :468])
    err_mm = 1000 * np.linalg.norm(aligned[:, lips] - verts[:, lips], axis=-1)
    # measured 0.50 mm median, 1.09 mm p95 (x 0.10, y 0.09, z 0.46): depth along the view axis is the
    # weakest direction
    assert np.median(err_mm) < 0.8 and np.percentile(err_mm, 95) < 1.5
    opening = lambda v: np.linalg.norm(v[:, 13] - v[:, 14], axis=-1)  # noqa: E731
    assert np.corrcoef(opening(got), opening(verts))[0, 1] > 0.95
    proj = project_points(got, c["cam_rotation"], c["cam_translation"], float(c["focal_px"][0]),
                          c["principal_point_px"][0])  # fmt: skip
    assert np.median(np.linalg.norm(proj[:, lips] - clean[:, lips], axis=-1)) < 0.5  # px, noise is 0.3
    # gaze motion is recovered; the clip-mean gaze trades with the iris position of the shape
    eye_err = np.degrees(c["pose_eye_left"][:, :2] - eyes[:, :2])
    assert np.median(np.abs(eye_err - eye_err.mean(0))) < 1.0 and np.abs(eye_err.mean(0)).max() < 5.0
    assert fitted.fit_info["expression_source"] == "landmarks" and fitted.fit_info["prior_mean"] == "zero"
    assert np.nanmedian(c["lip_residual_px"][found]) < 0.6 and np.isnan(c["lip_residual_px"][~found]).all()
    assert fitted.stats["lip"]["lip_r"] > 0.95  # the project's own figures (hdtf3d.fitting.lip_metrics)


def _similarity_align(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Per-frame least-squares similarity (Umeyama) of ``src (N, V, 3)`` onto ``dst``; aligned src."""
    mu_s, mu_d = src.mean(1, keepdims=True), dst.mean(1, keepdims=True)
    a, b = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(np.einsum("nvi,nvj->nij", b, a))
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones((src.shape[0], 3))
    fix[:, 2] = d
    rot = (u * fix[:, None, :]) @ vt
    scale = np.sum(sig * fix, 1) / np.sum(a**2, axis=(1, 2))
    return scale[:, None, None] * np.einsum("nij,nvj->nvi", rot, a) + mu_d

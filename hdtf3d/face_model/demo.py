"""Build the openly licensed demo face model (NOT FLAME) on MediaPipe's canonical face mesh.

Deterministic on one CPU: the same ``canonical_face_model.obj`` gives byte-identical files. Another
CPU (other SIMD cos/exp and BLAS kernels) may round a float32 value the other way: a rebuild there
matches the shipped arrays within 1e-6 of each array's peak (tests/face_model/test_demo_model.py);
the shipped files are the reference (their sha256 is in the bundled asset manifest).

* Vertices: the 468 canonical-mesh vertices (the obj is in centimetres with x to the subject's
  left, y up, z out of the face -- already the schema's model space) converted to metres, plus 10
  iris points (ids 468..477: 468 = centre of the subject's right iris, 469..472 its ring; 473 =
  centre of the left iris, 474..477 its ring). Ring order: image-oriented for both eyes, as the
  perception stage assembles them after un-mirroring the flipped eye (centre, image right, image up,
  image left, image down), i.e. (+x, +y, -x, -y) in model space for both irises.
* Faces: the obj's 898 triangles (0-based) plus 8 iris-disc triangles (centre + two ring points)
  so that every landmark, iris included, lies on the surface.
* Joints (global, neck, jaw, left eye, right eye), regressed exactly by a locality-weighted
  min-norm affine J_regressor over the mesh vertices: eyes 12 mm (eyeball radius) behind the iris
  centres; jaw hinge on the midline at the height and depth of the lower ear (vertex 93/323);
  neck half-way between hinge and chin in height, 3 cm behind the hinge; global 2 cm below it.
* Skinning: iris points -> their eye joint; lower lip -> jaw, upper lip -> neck, mouth corners
  shared; elsewhere a smoothstep of the angle below the hinge (a narrow band between the inner
  lips at the midline, widening towards the cheeks); the rest -> neck. A jaw-open is therefore a
  real rotation of the jaw joint. Pose correctives (posedirs) are zero.
* Shape basis (300): first 60 mouth fields (lip thickness, mouth width, height and protrusion: the
  lips' contours are fitted landmarks, and a face model whose lips are thinner or thicker than the
  subject's cannot match the inner and the outer contour at once): cosine fields of orders 0..3 over
  the lips' bounding box windowed by a 15 mm Gaussian at the mouth, peak displacement 2 mm; then 3-D
  cosine fields cos(pi i u) cos(pi j v) cos(pi k w) over the template's bounding box (u, v, w in
  [0, 1]) per displacement axis, ordered by frequency i+j+k (constant translations left out), scaled
  to an RMS vertex displacement of 4 mm / sqrt(1 + n / 10) for the n-th of them. All Gram-Schmidt
  orthonormalised in that order.
* Expression basis (100): 12 named mouth/face motions first (see ``_NAMED_EXPRESSIONS``), then
  cosine fields windowed to the lower face, orthonormalised in order and scaled to a peak
  displacement of 6 mm (named) and 3 mm / sqrt(1 + n / 10) (others).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from hdtf3d.errors import AssetError
from hdtf3d.face_model.flame import NUM_EXPR_BASIS, NUM_SHAPE_BASIS, FaceModelData, save_face_model_npz
from hdtf3d.face_model.landmarks import LandmarkEmbedding, save_mediapipe_embedding

DEMO_NAME = "hdtf3d-demo-face-model"
IRIS_RADIUS_M = 0.0059  # human iris diameter is ~11.7 mm
EYEBALL_RADIUS_M = 0.012
RIGHT_EYE = (33, 7, 163, 144, 145, 153, 154, 155, 133, 246, 161, 160, 159, 158, 157, 173)
LEFT_EYE = (263, 249, 390, 373, 374, 380, 381, 382, 362, 466, 388, 387, 386, 385, 384, 398)
LIP_UPPER = (185, 40, 39, 37, 0, 267, 269, 270, 409, 191, 80, 81, 82, 13, 312, 311, 310, 415)
LIP_LOWER = (146, 91, 181, 84, 17, 314, 405, 321, 375, 95, 88, 178, 87, 14, 317, 402, 318, 324)
MOUTH_CORNERS = (61, 291, 78, 308)
EAR_LOW = (93, 323)
CHIN, UPPER_INNER_LIP, LOWER_INNER_LIP = 152, 13, 14
MOUTH_SHAPE_ORDER = 3  # mouth identity fields: orders 0..3 -> 60 shape components first
MOUTH_SHAPE_PEAK_M = 0.002
BROWS = (70, 63, 105, 66, 107, 336, 296, 334, 293, 300)
UPPER_LIDS = (159, 386)
CHEEKS = (50, 280)


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(N, 3)`` (file units) and 0-based triangles ``(F, 3)`` of a Wavefront obj."""
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    try:
        for line in Path(path).read_text().splitlines():
            tok = line.split()
            if tok and tok[0] == "v":
                verts.append([float(t) for t in tok[1:4]])
            elif tok and tok[0] == "f":
                faces.append([int(t.split("/")[0]) - 1 for t in tok[1:4]])
    except (OSError, ValueError) as exc:
        raise AssetError(path, f"cannot read obj: {exc}") from exc
    if len(verts) != 468 or not faces:
        raise AssetError(path, f"expected MediaPipe's 468-vertex canonical mesh, got {len(verts)} vertices")
    return np.asarray(verts), np.asarray(faces, dtype=np.int64)


def iris_points(v: np.ndarray) -> np.ndarray:
    """The 10 iris points ``(10, 3)`` (ids 468..477) from the eye-contour landmarks of ``v (468, 3)``."""
    out = []
    for contour, sx in ((RIGHT_EYE, 1.0), (LEFT_EYE, 1.0)):
        c = v[list(contour)].mean(0)
        r = IRIS_RADIUS_M
        ring = [(sx * r, 0.0), (0.0, r), (-sx * r, 0.0), (0.0, -r)]
        out.append(c)
        out.extend(c + np.array([dx, dy, 0.0]) for dx, dy in ring)
    return np.asarray(out)


def joint_positions(v: np.ndarray) -> np.ndarray:
    """Anatomical joints ``(5, 3)``: global, neck, jaw, left eye, right eye (``v (478, 3)`` metres)."""
    ear = v[list(EAR_LOW)].mean(0)
    jaw = np.array([0.0, ear[1], ear[2]])
    neck = np.array([0.0, 0.5 * (jaw[1] + v[CHIN, 1]), jaw[2] - 0.03])
    root = neck - np.array([0.0, 0.02, 0.0])
    back = np.array([0.0, 0.0, EYEBALL_RADIUS_M])
    return np.stack([root, neck, jaw, v[473] - back, v[468] - back])


def joint_regressor(v: np.ndarray, joints: np.ndarray, sigma: float = 0.03) -> np.ndarray:
    """``(J, V)`` rows with ``row @ v == joint`` exactly and ``sum(row) == 1``.

    Each row is the locality-weighted min-norm affine combination of the 468 mesh vertices:
    minimise ``sum_i (w_i / s_i)^2`` with ``s_i = exp(-d_i^2 / (2 sigma^2))``, ``d_i`` the distance
    from vertex i to the joint, subject to the 4 affine constraints.
    """
    reg = np.zeros((joints.shape[0], v.shape[0]))
    mesh = v[:468]
    a = np.vstack([mesh.T, np.ones(len(mesh))])  # (4, 468)
    for j, p in enumerate(joints):
        s2 = np.exp(-((mesh - p) ** 2).sum(1) / sigma**2)
        reg[j, :468] = s2 * (a.T @ np.linalg.solve((a * s2) @ a.T, np.append(p, 1.0)))
    return reg


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def skinning_weights(v: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """``(V, 5)`` weights (see module docstring)."""
    jaw = joints[2]

    def angle(p: np.ndarray) -> np.ndarray:  # degrees below the horizontal through the hinge
        return np.degrees(np.arctan2(-(p[..., 1] - jaw[1]), p[..., 2] - jaw[2]))

    spread = np.minimum(np.abs(v[:, 0]) / np.abs(v[:468, 0]).max(), 1.0)
    lo = angle(v[UPPER_INNER_LIP]) - 6.0 * spread
    hi = angle(v[LOWER_INNER_LIP]) + 6.0 * spread
    w_jaw = _smoothstep((angle(v) - lo) / (hi - lo))
    w_jaw[list(LIP_UPPER)] = 0.0
    w_jaw[list(LIP_LOWER)] = 1.0
    w_jaw[list(MOUTH_CORNERS)] = 0.5
    w = np.zeros((v.shape[0], 5))
    w[:, 2] = w_jaw
    w[:, 1] = 1.0 - w_jaw
    w[468:473] = np.eye(5)[4]
    w[473:478] = np.eye(5)[3]
    return w


def _cosine_fields(
    v: np.ndarray, max_order: int, box: tuple[np.ndarray, np.ndarray] | None = None, min_order: int = 1
) -> list[np.ndarray]:
    """Displacement fields ``(V, 3)`` e_axis * cos(pi i u) cos(pi j v) cos(pi k w), ordered by i+j+k
    (``min_order`` .. ``max_order``), with (u, v, w) the position in ``box`` (default: ``v``'s bounds)."""
    lo, hi = box if box is not None else (v.min(0), v.max(0))
    u = (v - lo) / (hi - lo)
    fields = []
    for order in range(min_order, max_order + 1):
        for i in range(order + 1):
            for j in range(order + 1 - i):
                k = order - i - j
                g = np.cos(np.pi * i * u[:, 0]) * np.cos(np.pi * j * u[:, 1]) * np.cos(np.pi * k * u[:, 2])
                for axis in range(3):
                    f = np.zeros_like(v)
                    f[:, axis] = g
                    fields.append(f)
    return fields


def _orthonormal(fields: list[np.ndarray], count: int) -> list[np.ndarray]:
    """Gram-Schmidt in order, skipping near-dependent fields, until ``count`` fields are kept."""
    kept: list[np.ndarray] = []
    for f in fields:
        r = f.reshape(-1).copy()
        for _ in range(2):  # re-orthogonalise once for numerical safety
            for q in kept:
                r -= (q @ r) * q
        if np.linalg.norm(r) > 1e-6 * np.linalg.norm(f):
            kept.append(r / np.linalg.norm(r))
        if len(kept) == count:
            return [q.reshape(f.shape) for q in kept]
    raise ValueError(f"only {len(kept)} independent fields, need {count}")


def _mouth_fields(v: np.ndarray, max_order: int) -> list[np.ndarray]:
    """Identity fields of the mouth (lip thickness, mouth width and position, lip protrusion): cosine
    fields of orders 0..max_order over the lips' bounding box (grown 30 %), windowed by a Gaussian of
    15 mm around the mouth centre, so they move the lip contours against each other."""
    lips = v[list(LIP_UPPER + LIP_LOWER + MOUTH_CORNERS)]
    lo, hi = lips.min(0), lips.max(0)
    pad = 0.15 * (hi - lo)
    window = _gauss(v, 0.5 * (v[UPPER_INNER_LIP] + v[LOWER_INNER_LIP]), 0.015)[:, None]
    window[468:] = 0.0  # the irises are not part of the mouth
    return [f * window for f in _cosine_fields(v, max_order, (lo - pad, hi + pad), min_order=0)]


def _gauss(v: np.ndarray, centre: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-((v - centre) ** 2).sum(1) / (2.0 * sigma**2))


def _named_expressions(v: np.ndarray, w_jaw: np.ndarray) -> list[np.ndarray]:
    """The first expression components (fields ``(V, 3)``), see ``_NAMED_EXPRESSIONS``."""
    mouth = 0.5 * (v[UPPER_INNER_LIP] + v[LOWER_INNER_LIP])
    g_mouth = _gauss(v, mouth, 0.02)
    corners = [_gauss(v, v[c], 0.012) for c in (61, 291)]
    side = np.sign(v[:, 0])
    ex, ey, ez = np.eye(3)
    upper = (1.0 - w_jaw) * g_mouth
    lower = w_jaw * g_mouth
    fields: dict[str, np.ndarray] = {
        "lips_apart": np.outer(upper, ey) - np.outer(lower, ey),
        "smile": np.outer((corners[0] + corners[1]), ey) + np.outer((corners[0] + corners[1]) * side, ex),
        "pucker": np.outer(g_mouth, ez) - np.outer(g_mouth * v[:, 0] / 0.03, ex),
        "mouth_wide": np.outer((corners[0] + corners[1]) * side, ex),
        "lower_lip_down": -np.outer(lower, ey),
        "upper_lip_raise": np.outer(upper, ey),
        "mouth_side": np.outer(g_mouth, ex),
        "cheek_puff": np.outer(_gauss(v, v[CHEEKS[0]], 0.02) + _gauss(v, v[CHEEKS[1]], 0.02), ez),
        "brow_raise": np.outer(sum(_gauss(v, v[b], 0.015) for b in BROWS), ey),
        "frown": -np.outer(sum(_gauss(v, v[b], 0.012) * -side for b in BROWS[4:6]), ex),
        "eyes_close": -np.outer(sum(_gauss(v, v[e], 0.006) for e in UPPER_LIDS), ey),
        "smile_left": np.outer(corners[1], ey) + np.outer(corners[1], ex),
    }
    return list(fields.values())


_NAMED_EXPRESSIONS = (
    "lips_apart smile pucker mouth_wide lower_lip_down upper_lip_raise mouth_side cheek_puff brow_raise "
    "frown eyes_close smile_left"
).split()


def _scale(fields: list[np.ndarray], size: Callable[[int], float], measure: str) -> np.ndarray:
    """Stack fields into ``(V, 3, N)`` scaled so each has RMS or peak vertex displacement ``size(n)`` m."""
    out = []
    for n, f in enumerate(fields):
        mag = np.linalg.norm(f, axis=1)
        ref = np.sqrt((mag**2).mean()) if measure == "rms" else mag.max()
        out.append(f * (size(n) / ref))
    return np.stack(out, axis=-1)


def build_demo_data(canonical_obj: Path) -> tuple[FaceModelData, LandmarkEmbedding]:
    """The demo model and its identity MediaPipe embedding, from ``canonical_face_model.obj``."""
    cm, faces = read_obj(canonical_obj)
    v468 = cm * 0.01  # the obj is in centimetres
    v = np.vstack([v468, iris_points(v468)])
    faces = np.vstack([faces, iris_triangles()])
    joints = joint_positions(v)
    weights = skinning_weights(v, joints)
    mouth = _mouth_fields(v, MOUTH_SHAPE_ORDER)
    shape = _orthonormal(mouth + _cosine_fields(v, 9), NUM_SHAPE_BASIS)
    n_mouth = len(mouth)
    shapedirs = np.concatenate(
        [_scale(shape[:n_mouth], lambda n: MOUTH_SHAPE_PEAK_M, "peak"),
         _scale(shape[n_mouth:], lambda n: 0.004 / np.sqrt(1.0 + n / 10.0), "rms")], axis=-1,
    )  # fmt: skip
    window = np.maximum(weights[:, 2], _gauss(v, v[CHIN], 0.05))[:, None]
    local = [f * window for f in _cosine_fields(v, 9)]
    named = _named_expressions(v, weights[:, 2])
    expr = _orthonormal(named + local, NUM_EXPR_BASIS)
    n_named = len(named)
    exprdirs = _scale(expr, lambda n: 0.006 if n < n_named else 0.003 / np.sqrt(1.0 + n / 10.0), "peak")
    data = FaceModelData(
        v_template=v,
        faces=faces,
        shapedirs=shapedirs,
        exprdirs=exprdirs,
        posedirs=np.zeros((36, v.shape[0] * 3)),
        j_regressor=joint_regressor(v, joints),
        parents=np.array([-1, 0, 1, 1, 1]),
        lbs_weights=weights,
        name=DEMO_NAME,
        is_demo=True,
    )
    return data, identity_embedding(v.shape[0], faces)


def identity_embedding(num_points: int, faces: np.ndarray) -> LandmarkEmbedding:
    """Embedding whose landmark i is vertex i: the first triangle using it, one-hot barycentric."""
    face_idx = np.zeros(num_points, dtype=np.int64)
    bary = np.zeros((num_points, 3))
    for i in range(num_points):
        hit = np.argwhere(faces == i)
        if not len(hit):
            raise ValueError(f"vertex {i} is in no triangle")
        face_idx[i], corner = hit[0]
        bary[i, corner] = 1.0
    return LandmarkEmbedding(face_idx=face_idx, bary=bary, landmark_ids=np.arange(num_points))


def iris_triangles() -> np.ndarray:
    """``(8, 3)`` iris-disc triangles (centre + two ring points), counter-clockwise seen from the front."""
    tris: list[list[int]] = []
    for centre, ccw in ((468, True), (473, True)):
        ring = [centre + 1 + r for r in range(4)]
        ring = ring if ccw else ring[::-1]
        tris.extend([centre, ring[r], ring[(r + 1) % 4]] for r in range(4))
    return np.asarray(tris, dtype=np.int64)


def build_demo_face_model(canonical_obj: Path, out_dir: Path) -> list[Path]:
    """Write ``demo_face_model.npz`` and ``demo_mediapipe_embedding.npz`` into ``out_dir``."""
    data, emb = build_demo_data(canonical_obj)
    out_dir.mkdir(parents=True, exist_ok=True)
    model_path = out_dir / "demo_face_model.npz"
    emb_path = out_dir / "demo_mediapipe_embedding.npz"
    meta = {
        "is_demo": True,
        "not_flame": "NOT FLAME: an openly licensed stand-in with FLAME's file layout",
        "licence": "Apache-2.0",
        "source": "MediaPipe canonical_face_model.obj (mediapipe/modules/face_geometry/data), "
        "built by hdtf3d.face_model.demo",
        "named_expressions": _NAMED_EXPRESSIONS,
        "posedirs": "zero (no pose correctives)",
    }
    save_face_model_npz(data, model_path, meta=meta, float32=True)
    save_mediapipe_embedding(emb, emb_path)
    return [model_path, emb_path]

"""What each export layout stores, as arrays (no I/O; :mod:`pipelines.export` writes the files).

``vertices`` — the VOCASET layout (Cudeiro et al., "Capture, Learning, and Synthesis of 3D Speaking
Styles", CVPR 2019) as FaceFormer (Fan et al., CVPR 2022), CodeTalker (Xing et al., CVPR 2023) and
SelfTalk (Peng et al., ACM MM 2023) read it from their ``vocaset/`` data folder:
``vertices_npy/<seq>.npy`` (N, V·3) float32 per sequence, ``wav/<seq>.wav``, and ``templates.pkl``
= {subject: (V, 3) neutral face}. Their loaders take the subject as the sequence name without its last
``_`` field (or as its first one) and the sentence number from its last two characters (FaceFormer's
VOCASET splits take sentences 1-40), so a sequence is named ``<subject>_<part>`` with parts 01, 02, ...
and its subject is the clip, its id written without ``_`` (``RD_Radio34_0`` -> ``RD-Radio34-0``):
each clip has its own fitted identity shape, and its template is the neutral face with that shape
(zero expression and poses). Vertices are the face model in use (FLAME or the demo model) in model
space, metres, posed by shape, expression, jaw, neck and eyes, without the head rotation/translation
(the camera), like VOCASET's registered meshes in their head frame.

``flame-npz`` — per sequence one ``.npz`` of FLAME parameters (our layout; key names follow FLAME's
PyTorch ``forward``: shape_params, expression_params, pose as global/neck/jaw/eyes): what FLAME-based
trainers such as EMOTE (Daněček et al., SIGGRAPH Asia 2023) and DiffPoseTalk (Sun et al., SIGGRAPH
2024) consume after a few lines of mapping. ``global_pose`` is the head rotation of this package's
camera convention (``cam_rotation``: X_cam = diag(1,-1,-1) R X + t); ``pose`` (N, 6) =
[global_pose, jaw_pose] is DiffPoseTalk's coefficient order. The masks say which frames were measured
(``face_found``), fitted (``fit_ok``), filled by the tracker's smoother (``interpolated``) or weak
(``low_confidence``).
"""

from __future__ import annotations

import numpy as np

from hdtf3d.face_model.flame import FaceModel
from hdtf3d.viz.geometry import FrameParams, posed_vertices

VERTEX_LAYOUT = "vertices"
FLAME_LAYOUT = "flame-npz"
LAYOUTS = (VERTEX_LAYOUT, FLAME_LAYOUT)
#: npz keys -> shapes (N frames, D_s shape, D_e expression); all float32 unless bool / scalar
FLAME_KEYS = {
    "shape": "(D_s,)", "expression": "(N, D_e)", "jaw_pose": "(N, 3)", "global_pose": "(N, 3)",
    "neck_pose": "(N, 3)", "eye_pose": "(N, 6) [left, right]", "pose": "(N, 6) [global, jaw]",
    "cam_translation": "(N, 3)", "focal_px": "(N,)", "principal_point_px": "(N, 2)",
    "image_size": "(2,) [width, height] int32", "fps": "() float64", "times_s": "(N,) float64",
    "face_found": "(N,) bool", "fit_ok": "(N,) bool", "interpolated": "(N,) bool",
    "low_confidence": "(N,) bool",
}  # fmt: skip


def sequence_vertices(model: FaceModel, params: FrameParams) -> np.ndarray:
    """(N, V·3) float32: every frame of ``params`` posed (head pose excluded, see module doc)."""
    n = params.expression.shape[0]
    verts = posed_vertices(model, params, np.arange(n))
    return np.ascontiguousarray(verts.reshape(n, -1), dtype=np.float32)


def neutral_template(model: FaceModel, shape: np.ndarray) -> np.ndarray:
    """(V, 3) float32: the face with ``shape`` (D_s,), zero expression and poses."""
    z = np.zeros((1, 3))
    out = model.forward(shape=np.asarray(shape, np.float64)[None], expression=np.zeros((1, model.n_expr)),
                        pose_jaw=z, pose_neck=z, pose_eye_left=z, pose_eye_right=z)  # fmt: skip
    return np.asarray(out.vertices[0], np.float32)


def flame_arrays(params: FrameParams, flags: dict[str, np.ndarray], fps: float, times_s: np.ndarray,
                 image_size: np.ndarray) -> dict[str, np.ndarray]:
    """The ``flame-npz`` arrays (:data:`FLAME_KEYS`) of N frames; flags: face_found, fit_ok,
    interpolated, low_confidence (N,) bool."""
    f32 = np.float32
    out: dict[str, np.ndarray] = {
        "shape": params.shape.astype(f32), "expression": params.expression.astype(f32),
        "jaw_pose": params.pose_jaw.astype(f32), "global_pose": params.cam_rotation.astype(f32),
        "neck_pose": params.pose_neck.astype(f32),
        "eye_pose": np.concatenate([params.pose_eye_left, params.pose_eye_right], 1).astype(f32),
        "pose": np.concatenate([params.cam_rotation, params.pose_jaw], 1).astype(f32),
        "cam_translation": params.cam_translation.astype(f32), "focal_px": params.focal_px.astype(f32),
        "principal_point_px": params.principal_point_px.astype(f32),
        "image_size": np.asarray(image_size, np.int32), "fps": np.array(fps, np.float64),
        "times_s": np.asarray(times_s, np.float64),
    }  # fmt: skip
    for name in ("face_found", "fit_ok", "interpolated", "low_confidence"):
        out[name] = np.asarray(flags[name], bool)
    return out

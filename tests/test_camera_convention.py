"""The schema's camera convention, checked on hand-computed pixels and across every implementation.

X_cam = F @ R(cam_rotation) @ X_model + t, F = diag(1, -1, -1); u = f X/Z + cx, v = f Y/Z + cy.
"""

from __future__ import annotations

import numpy as np
import torch

from hdtf3d.fitting.projection import project_points, weak_perspective_full
from hdtf3d.train.geometry import project as project_torch

F, PP = 1000.0, np.array([640.0, 360.0])
T = np.array([[0.0, 0.0, 1.0]])


def _px(point: tuple[float, float, float], rotvec: tuple[float, float, float]) -> np.ndarray:
    return project_points(np.array([[point]]), np.array([rotvec]), T, F, PP)[0, 0]


def test_frontal_face_up_is_image_up_and_left_is_image_right() -> None:
    np.testing.assert_allclose(_px((0.0, 0.1, 0.0), (0, 0, 0)), [640.0, 260.0])  # model +y -> above centre
    # the subject's left -> image right
    np.testing.assert_allclose(_px((0.1, 0.0, 0.0), (0, 0, 0)), [740.0, 360.0])
    # a point out of the face (towards the camera) is nearer: z = 1 - 0.1
    np.testing.assert_allclose(_px((0.1, 0.0, 0.1), (0, 0, 0)), [640.0 + 1000.0 * 0.1 / 0.9, 360.0])


def test_yaw_of_90_degrees_turns_the_nose_to_image_right() -> None:
    # R_y(+90deg): model +z (nose) -> model +x (subject's left) -> image right, at the head's depth
    np.testing.assert_allclose(_px((0.0, 0.0, 0.1), (0, np.pi / 2, 0)), [740.0, 360.0], atol=1e-9)
    # and the subject's left ear (+x) turns away from the camera: depth 1.1, on the optical axis
    np.testing.assert_allclose(_px((0.1, 0.0, 0.0), (0, np.pi / 2, 0)), [640.0, 360.0], atol=1e-9)


def test_roll_rotates_in_the_image_plane() -> None:
    # R_z(+90deg): model +x -> model +y -> image up
    np.testing.assert_allclose(_px((0.1, 0.0, 0.0), (0, 0, np.pi / 2)), [640.0, 260.0], atol=1e-9)


def test_numpy_and_torch_projections_agree() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 0.08, (4, 30, 3))
    rot = rng.normal(0, 0.4, (4, 3))
    tr = np.column_stack([rng.normal(0, 0.05, (4, 2)), rng.uniform(0.5, 1.5, 4)])
    ref = project_points(pts, rot, tr, F, PP)
    got = project_torch(torch.tensor(pts), torch.tensor(rot), torch.tensor(tr), torch.full((4,), F),
                        torch.tensor(np.tile(PP, (4, 1)))).numpy()  # fmt: skip
    np.testing.assert_allclose(got, ref, atol=1e-9)


def test_weak_perspective_full_matches_a_distant_camera() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(0, 0.05, (1, 50, 3)) * np.array([1, 1, 0.01])  # nearly flat face
    rot, tr = np.array([[0.1, -0.2, 0.05]]), np.array([[0.02, -0.01, 20.0]])
    s, u0, v0 = weak_perspective_full(rot, tr, F, PP, model_points=pts)[0]
    from scipy.spatial.transform import Rotation

    x = Rotation.from_rotvec(rot[0]).apply(pts[0])
    ortho = np.column_stack([u0 + s * x[:, 0], v0 - s * x[:, 1]])
    np.testing.assert_allclose(ortho, project_points(pts, rot, tr, F, PP)[0], atol=0.01)

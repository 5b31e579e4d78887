"""RANSAC PnP of one frame with pycolmap (initialisation and tracking-loss recovery).

pycolmap is imported when the first solver is made (~0.12 s): a clip whose frames the batched solver
fits needs none."""

from __future__ import annotations

from typing import Any

import numpy as np

from hdtf3d import interrupts
from hdtf3d.fitting.config import CameraConfig


def _pycolmap() -> Any:
    import pycolmap

    interrupts.reassert()  # pycolmap (glog) installs a SIGTERM handler that dumps a native stack trace
    return pycolmap


class PoseSolver:
    """pycolmap LO-RANSAC PnP + refinement for one ``SIMPLE_PINHOLE`` camera (f, cx, cy).

    Points: ``points2d (M, 2)`` full-frame pixels and ``points3d (M, 3)`` model coordinates, with
    weighted landmarks already replicated (pycolmap has no per-point weights). The pose is
    pycolmap's ``cam_from_world``: rotation ``F @ R(cam_rotation)``, translation ``t``.
    """

    def __init__(self, image_size: tuple[int, int], focal_px: float, principal_point: np.ndarray,
                 config: CameraConfig) -> None:
        width, height = image_size
        self.pycolmap = pycolmap = _pycolmap()
        self.camera = pycolmap.Camera(
            model="SIMPLE_PINHOLE", width=int(width), height=int(height),
            params=[float(focal_px), float(principal_point[0]), float(principal_point[1])],
        )
        self.estimation = pycolmap.AbsolutePoseEstimationOptions()
        self.estimation.ransac.max_error = config.ransac_max_error_px
        self.estimation.ransac.random_seed = config.ransac_seed
        self.estimation.ransac.max_num_trials = config.ransac_max_trials
        self.refinement = pycolmap.AbsolutePoseRefinementOptions()
        self.refinement.loss_function_scale = config.robust_scale_px  # Cauchy loss scale, px

    def ransac(self, points2d: np.ndarray, points3d: np.ndarray) -> np.ndarray | None:
        """``cam_from_world`` as a ``(3, 4)`` matrix [Rc | t], or None when PnP fails."""
        res = self.pycolmap.estimate_and_refine_absolute_pose(
            np.ascontiguousarray(points2d), np.ascontiguousarray(points3d), self.camera, self.estimation,
            self.refinement,
        )
        return None if res is None else np.asarray(res["cam_from_world"].matrix())

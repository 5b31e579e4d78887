"""Torch twin of :class:`hdtf3d.face_model.flame.FaceModel` (differentiable, same lbs code)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from hdtf3d.face_model import lbs
from hdtf3d.face_model.flame import FaceModelData, FaceModelOutput, check_sizes, check_width, pack_params


class FaceModelTorch(nn.Module):
    """FLAME forward pass as an ``nn.Module``; model arrays are buffers of ``dtype`` (default float32)."""

    v_template: torch.Tensor
    dirs: torch.Tensor
    posedirs: torch.Tensor
    j_regressor: torch.Tensor
    lbs_weights: torch.Tensor
    faces: torch.Tensor

    def __init__(
        self, data: FaceModelData, n_shape: int = 100, n_expr: int = 50, dtype: torch.dtype = torch.float32
    ) -> None:
        super().__init__()
        check_sizes(data, n_shape, n_expr)
        self.n_shape, self.n_expr = n_shape, n_expr
        self.parents = data.parents.copy()
        dirs = np.concatenate([data.shapedirs[..., :n_shape], data.exprdirs[..., :n_expr]], axis=-1)
        for name, arr in (
            ("v_template", data.v_template),
            ("dirs", dirs),
            ("posedirs", data.posedirs),
            ("j_regressor", data.j_regressor),
            ("lbs_weights", data.lbs_weights),
        ):
            self.register_buffer(name, torch.as_tensor(arr, dtype=dtype))
        self.register_buffer("faces", torch.as_tensor(data.faces, dtype=torch.int64))

    def _pad(self, value: torch.Tensor | None, n: int, b: int, what: str) -> torch.Tensor:
        like = self.v_template
        if value is None:
            return torch.zeros((b, n), dtype=like.dtype, device=like.device)
        check_width(tuple(value.shape), n, what)
        return nn.functional.pad(value.to(like.dtype), (0, n - value.shape[1]))

    def forward(
        self,
        shape: torch.Tensor | None = None,
        expression: torch.Tensor | None = None,
        pose_global: torch.Tensor | None = None,
        pose_neck: torch.Tensor | None = None,
        pose_jaw: torch.Tensor | None = None,
        pose_eye_left: torch.Tensor | None = None,
        pose_eye_right: torch.Tensor | None = None,
    ) -> FaceModelOutput[torch.Tensor]:
        """Same arguments and defaults as :meth:`FaceModel.forward`, as tensors."""
        params = {
            "shape": shape,
            "expression": expression,
            "pose_global": pose_global,
            "pose_neck": pose_neck,
            "pose_jaw": pose_jaw,
            "pose_eye_left": pose_eye_left,
            "pose_eye_right": pose_eye_right,
        }
        coeffs, pose = pack_params(
            self._pad, lambda xs: torch.cat(xs, dim=1), self.n_shape, self.n_expr, params
        )
        verts, joints = lbs.lbs(
            coeffs,
            pose,
            self.v_template,
            self.dirs,
            self.posedirs,
            self.j_regressor,
            self.parents,
            self.lbs_weights,
        )
        return FaceModelOutput(vertices=verts, joints=joints)

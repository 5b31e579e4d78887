"""Training losses of paper §3.3 that need neither a renderer nor an emotion network.

- Regression (eq. 9): per frame ``||psi~_t - psi_t||_2 + ||jaw~_t - jaw_t||_2`` (L2 norms, not squared).
- Mouth closure (eq. 10): the predicted mesh's upper and lower (inner) lip landmarks are re-projected
  with the frame's camera and compared with the ground-truth 2D lip landmarks (``landmarks_px``) by an
  L1 distance on x and on y. As in the paper it applies to every frame of the window (not only closed-mouth
  frames); frames without detected landmarks or without a camera are masked out. Pixel coordinates are
  normalised by the image size to [-1, 1] (x by the width, y by the height) so that the paper's weight of
  0.1 is independent of the video resolution.

The paper sums over the T frames; here every loss is the mean over the valid frames of the batch (the
sum over T divided by a constant T), which keeps the learning rate independent of the window length.
Photometric (eq. 11) and emotion-consistency (eq. 12) losses are out of scope (no renderer / ENet).
"""

from __future__ import annotations

import torch

from hdtf3d.train.geometry import FaceGeometry, project


def _masked_mean(per_frame: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return per_frame.mean()
    m = mask.to(per_frame.dtype)
    return (per_frame * m).sum() / m.sum().clamp(min=1.0)


def regression_loss(pred_expression: torch.Tensor, pred_jaw: torch.Tensor, expression: torch.Tensor,
                    jaw: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. 9. pred_expression, expression: (B, T, 50); pred_jaw, jaw: (B, T, 3); mask: (B, T) bool.

    Returns the mean over (masked) frames of the two per-frame L2 norms. A tiny epsilon inside the square
    root keeps the gradient finite at a perfect fit.
    """
    e = torch.sqrt(((pred_expression - expression) ** 2).sum(-1) + 1e-12)
    j = torch.sqrt(((pred_jaw - jaw) ** 2).sum(-1) + 1e-12)
    return _masked_mean(e + j, mask)


def normalise_pixels(points: torch.Tensor, image_size: torch.Tensor) -> torch.Tensor:
    """Pixels (..., K, 2) with image_size (..., 2) = (w, h) -> [-1, 1] coordinates (..., K, 2)."""
    size = image_size.to(points.dtype)[..., None, :]
    return points / size * 2.0 - 1.0


def mouth_closure_loss(pred_lips_px: torch.Tensor, gt_lips_px: torch.Tensor, image_size: torch.Tensor,
                       mask: torch.Tensor) -> torch.Tensor:
    """Eq. 10. pred_lips_px, gt_lips_px: (N, K, 2) pixels; image_size: (N, 2); mask: (N,) bool.

    Per frame ``||k~_x - k_x||_1 + ||k~_y - k_y||_1`` on normalised coordinates (which is the L1 norm of
    the whole (K, 2) difference), averaged over the masked frames. Masked-out frames may hold NaN.
    """
    pred = normalise_pixels(pred_lips_px, image_size)
    gt = normalise_pixels(torch.nan_to_num(gt_lips_px), image_size)
    per_frame = (pred - gt).abs().sum(dim=(-1, -2))
    per_frame = torch.where(mask, per_frame, torch.zeros_like(per_frame))
    return _masked_mean(per_frame, mask)


def predicted_lips_px(geometry: FaceGeometry, batch: dict[str, torch.Tensor], pred_expression: torch.Tensor,
                      pred_jaw: torch.Tensor) -> torch.Tensor:
    """Re-project the predicted inner lips of every frame of a batch.

    batch: the dataset's collated window dict (shape (B, 100), pose_neck/pose_eye_* (B, 3),
    cam_rotation/cam_translation (B, T, 3), focal_px (B, T), principal_point_px (B, T, 2));
    pred_expression (B, T, 50), pred_jaw (B, T, 3) -> (B*T, K, 2) pixels.
    NaN camera values (masked frames) are zeroed first so that no NaN reaches the gradient.
    """
    b, t = pred_jaw.shape[:2]

    def flat(name: str) -> torch.Tensor:
        x = torch.nan_to_num(batch[name])
        return x.reshape(b * t, *x.shape[2:])

    lips = geometry.lips(geometry.window_vertices(batch, pred_expression, pred_jaw))
    translation = flat("cam_translation")
    translation = torch.where(translation[:, 2:3] > 0, translation, torch.tensor([0.0, 0.0, 1.0]))
    return project(lips, flat("cam_rotation"), translation, flat("focal_px"), flat("principal_point_px"))

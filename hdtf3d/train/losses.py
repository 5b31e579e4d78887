"""Training losses of paper §3.3 that need neither a renderer nor an emotion network.

- Regression (eq. 9): per frame ``||psi~_t - psi_t||_2 + ||jaw~_t - jaw_t||_2`` (L2 norms, not squared).
- Mouth closure (eq. 10): every lip landmark of the predicted mesh ("all 2D landmarks of the upper and
  lower lip": MediaPipe's outer and inner contours of both lips, 40 ids, those the face model's embedding
  holds) is re-projected with the frame's camera and compared with the detected 2D lip landmarks
  (``landmarks_px``) by an L1 distance on x and on y. As in the paper it applies to every frame of the
  window (not only closed-mouth frames); frames without detected landmarks, face box or camera are
  masked out.

  Normalisation: *face-box coordinates*. Both point sets are mapped with the ground-truth frame's face
  box (``det_box_xyxy``, the box of the 468 tracked mesh points): ``(p - box centre) / (side / 2)`` with
  ``side = max(box width, box height)``, so the face spans [-1, 1]. Why: the paper's landmarks live in
  EMOCA's face crop, so its weight lambda_mc = 0.1 was tuned for coordinates relative to the face, not
  to the frame. Dividing by the image size instead would make the loss 3-5x weaker for a face filling
  a fifth to a third of the frame and would change with the framing; face-box units do not.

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


def face_box_coordinates(points: torch.Tensor, box_xyxy: torch.Tensor) -> torch.Tensor:
    """Pixels (..., K, 2) with a face box (..., 4) = (x0, y0, x1, y1) -> face-box units (..., K, 2).

    ``(p - centre) / (side / 2)``, side = max(width, height) of the box: the face spans [-1, 1].
    """
    box = box_xyxy.to(points.dtype)
    centre = (box[..., :2] + box[..., 2:]) / 2.0
    half = torch.maximum(box[..., 2] - box[..., 0], box[..., 3] - box[..., 1]).clamp(min=1e-6) / 2.0
    return (points - centre[..., None, :]) / half[..., None, None]


def mouth_closure_loss(pred_lips_px: torch.Tensor, gt_lips_px: torch.Tensor, face_box: torch.Tensor,
                       mask: torch.Tensor) -> torch.Tensor:
    """Eq. 10. pred_lips_px, gt_lips_px: (N, K, 2) pixels; face_box: (N, 4) xyxy; mask: (N,) bool.

    Per frame ``||k~_x - k_x||_1 + ||k~_y - k_y||_1`` in face-box units (which is the L1 norm of the
    whole (K, 2) difference), averaged over the masked frames. Masked-out frames may hold NaN.
    """
    box = torch.nan_to_num(face_box, nan=0.0)
    box = torch.where(mask[:, None], box, torch.tensor([0.0, 0.0, 2.0, 2.0], dtype=box.dtype))
    pred = face_box_coordinates(pred_lips_px, box)
    gt = face_box_coordinates(torch.nan_to_num(gt_lips_px), box)
    per_frame = (pred - gt).abs().sum(dim=(-1, -2))
    per_frame = torch.where(mask, per_frame, torch.zeros_like(per_frame))
    return _masked_mean(per_frame, mask)


def predicted_lips_px(geometry: FaceGeometry, batch: dict[str, torch.Tensor], pred_expression: torch.Tensor,
                      pred_jaw: torch.Tensor) -> torch.Tensor:
    """Re-project the predicted lip points (all embedded lip ids) of every frame of a batch.

    batch: the dataset's collated window dict (shape (B, 100), pose_neck/pose_eye_* (B, 3),
    cam_rotation/cam_translation (B, T, 3), focal_px (B, T), principal_point_px (B, T, 2));
    pred_expression (B, T, 50), pred_jaw (B, T, 3) -> (B*T, K, 2) pixels.
    NaN camera values (masked frames) are zeroed first so that no NaN reaches the gradient.
    """
    b, t = pred_jaw.shape[:2]

    def flat(name: str) -> torch.Tensor:
        x = torch.nan_to_num(batch[name])
        return x.reshape(b * t, *x.shape[2:])

    lips = geometry.mouth(geometry.window_vertices(batch, pred_expression, pred_jaw))
    translation = flat("cam_translation")
    translation = torch.where(translation[:, 2:3] > 0, translation, torch.tensor([0.0, 0.0, 1.0]))
    return project(lips, flat("cam_rotation"), translation, flat("focal_px"), flat("principal_point_px"))

"""How much of the lip motion seen in the video the stored parameters explain (model vs detected).

Definitions (the project's own copy of the reference measurement ``lip_signal``), over the frames
``ok`` where the model is posed and projected:

- ``face_w_px``: median width of the detection box; relative figures divide by it.
- ``lip_err_px``: mean distance between projected and detected inner-lip landmarks (the 20 of
  ``INNER_LIP``), over landmarks and frames; ``lip_err_median_px`` the median over frames of the
  per-frame mean. ``lip_residual_px`` (per frame) is that per-frame mean.
- ``all_err_px``: the same over every landmark of the model's embedding (median over frames).
- ``lip_r``: Pearson r of the inner-lip opening |13 - 14|, model vs detected; ``open_mae_px``.
- ``lip_acc_model_px`` / ``lip_acc_detected_px``: mean norm of the frame-to-frame second difference
  of the inner-lip landmarks over runs of three ok frames (smoothness; lower = smoother).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hdtf3d.order_stats import median

#: MediaPipe inner-lip loop: upper 78..308 then lower 95..324 (the corners once)
INNER_LIP = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308, 95, 88, 178, 87, 14, 317, 402, 318, 324)


def lip_residual_px(model_px: np.ndarray, detected_px: np.ndarray, landmark_ids: np.ndarray) -> np.ndarray:
    """Per-frame mean inner-lip landmark error ``(N,)`` px (NaN where either side is missing).

    model_px (N, K, 2) projected model landmarks for embedding ids ``landmark_ids (K,)``;
    detected_px (N, 478, 2). Lip landmarks absent from the embedding are skipped; NaN if none.
    """
    ids = list(np.asarray(landmark_ids).tolist())
    have = [i for i in INNER_LIP if i in ids]
    if not have:
        return np.full(model_px.shape[0], np.nan)
    cols = [ids.index(i) for i in have]
    err = np.linalg.norm(model_px[:, cols] - detected_px[:, have], axis=-1)
    return err.mean(axis=1)


def _acc(a: np.ndarray, ok3: np.ndarray) -> float:
    if not ok3.any():
        return float("nan")
    d2 = np.linalg.norm(a[2:] - 2 * a[1:-1] + a[:-2], axis=-1)  # (N-2, L)
    return float(np.mean(d2[ok3]))


def lip_signal(
    model_px: np.ndarray, detected_px: np.ndarray, landmark_ids: np.ndarray, ok: np.ndarray, face_w_px: float
) -> dict[str, Any]:
    """The figures of the module docstring as a dict (floats; NaN where not measurable).

    model_px (N, K, 2) projected model landmarks (embedding order), detected_px (N, 478, 2),
    landmark_ids (K,), ok (N,) frames to use, face_w_px the face width.
    """
    ok = np.asarray(ok, bool) & np.isfinite(model_px).all((1, 2)) & np.isfinite(detected_px).all((1, 2))
    ids = list(np.asarray(landmark_ids).tolist())
    nan = float("nan")
    out: dict[str, Any] = {"frames": int(ok.sum()), "face_w_px": float(face_w_px)}
    have = [i for i in INNER_LIP if i in ids]
    if not ok.any() or 13 not in ids or 14 not in ids:
        return out | dict.fromkeys(("lip_err_px", "lip_err_median_px", "lip_err_rel", "all_err_px",
                                    "all_err_rel", "lip_r", "open_mae_px", "lip_acc_model_px",
                                    "lip_acc_detected_px", "det_open_std_px"), nan)  # fmt: skip
    res = lip_residual_px(model_px[ok], detected_px[ok], np.asarray(ids))
    all_err = np.linalg.norm(model_px[ok] - detected_px[ok][:, ids], axis=-1).mean(1)
    o_det = np.linalg.norm(detected_px[ok, 13] - detected_px[ok, 14], axis=1)
    o_mod = np.linalg.norm(model_px[ok, ids.index(13)] - model_px[ok, ids.index(14)], axis=1)
    r = float(np.corrcoef(o_det, o_mod)[0, 1]) if o_det.std() > 0 and o_mod.std() > 0 else nan
    ok3 = ok[2:] & ok[1:-1] & ok[:-2]
    cols = [ids.index(i) for i in have]
    lip_err = float(res.mean())
    return out | {
        "lip_err_px": lip_err,
        "lip_err_median_px": median(res),
        "lip_err_rel": lip_err / face_w_px,
        "all_err_px": median(all_err),
        "all_err_rel": median(all_err) / face_w_px,
        "lip_r": r,
        "open_mae_px": float(np.mean(np.abs(o_det - o_mod))),
        "lip_acc_model_px": _acc(model_px[:, cols], ok3),
        "lip_acc_detected_px": _acc(detected_px[:, have], ok3),
        "det_open_std_px": float(o_det.std()),
    }

"""``hdtf3d evaluate``: the paper's metrics (§4.2) for a checkpoint next to two reference predictors.

Each scored clip is cut into non-overlapping windows of the model's T frames (paper: T = 12 at test
time; frames after the last full window, or in windows with unusable frames, are not scored). Three
predictions are scored on the same windows against the tracked psi/jaw, posed with the clip identity
(beta, neck, eyes shared by prediction and ground truth, so only psi and jaw differ):

- ``model``: the checkpoint (a clip of a training speaker uses that speaker's style, others ``style``);
- ``mean``: the training set's mean psi and jaw (usable frames of the ``train`` split of SHARDS) held
  still: what a model that ignores the audio scores at best in the distance errors;
- ``shifted``: the clip's own ground truth one window later (window k scored with window k+1's psi/jaw,
  the last with the first): real, plausibly-moving lips at the wrong time. Clips with a single window
  have no such partner and are left out of this baseline only (its ``windows`` count says how many).

Every predictor reports both readings (see :mod:`hdtf3d.train.metrics`), ``mouth_open_r``: the
Pearson correlation, per clip over its scored frames (then averaged, weighted by frames), between
predicted and tracked inner-lip opening (mean
distance of the paired inner upper/lower lip points of the posed meshes), and
``mouth_open_r_detected``: the same against the opening of the detected MediaPipe landmarks (face-box
units, frames with landmarks), which does not depend on how well the tracker's parameters fit them.
None where undefined (the still mean baseline).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import default_collate

from hdtf3d.errors import ShardError
from hdtf3d.shards.reader import read_shard
from hdtf3d.train.config import DataConfig
from hdtf3d.train.dataset import ShardWindows, manifest_clips, usable_frames
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.metrics import pearson_r, window_metrics
from hdtf3d.train.model import one_hot
from hdtf3d.train.trainer import load_checkpoint

SPLITS = ("test", "train", "all")
PREDICTORS = ("model", "mean", "shifted")
READINGS = {
    "paper": "LDE/LVE/EDE/EVE: the paper's eqs. 17-18, metres of face-model space: per frame the L2 norm "
             "of the whole flattened vertex-set difference (grows with sqrt(vertex count)), velocity "
             "errors one norm per window / (T-1)",
    "mm": "*_mm: mean over frames and vertices of the per-vertex distance, millimetres (velocity errors: "
          "mm per frame)",
}


def train_mean(shard_dir: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean psi (50,) and jaw (3,) over the usable frames of the train split, and the frame count."""
    sums, count = None, 0
    for _clip_id, shard, _wav, split, _speaker in manifest_clips(shard_dir)[0]:
        if split != "train":
            continue
        s = read_shard(shard)
        e, j = s.array("expression").astype(np.float64), s.array("pose_jaw").astype(np.float64)
        ok = usable_frames(s.array("face_found"), s.array("interpolated"), e, j)
        part = np.concatenate([e[ok], j[ok]], axis=1).sum(0)
        sums = part if sums is None else sums + part
        count += int(ok.sum())
    if sums is None or count == 0:
        raise ShardError(shard_dir, "no usable train frame to take the mean-expression baseline from")
    mean = (sums / count).astype(np.float32)
    return mean[:50], mean[50:], count


def _no_windows_message(split: str, window: int, clips_in_split: int) -> str:
    if split == "test":
        return (f"no 'test' clip has {window} usable frames in a row ({clips_in_split} clips have split "
                "'test' in the manifest): make a test split when building the dataset (hdtf3d dataset "
                "... --split-test K) or score other clips with --split train / --split all")
    return f"no '{split}' clip has {window} usable frames in a row ({clips_in_split} clips in the split)"


def _openings(lips: torch.Tensor, pairs: np.ndarray) -> np.ndarray:
    """Lip points (N, K, D), pairs (P, 2) -> (N,) mean distance of the pairs."""
    p = torch.as_tensor(pairs)
    return torch.linalg.norm(lips[:, p[:, 0]] - lips[:, p[:, 1]], dim=-1).mean(-1).numpy()


def _detected_openings(batch: dict[str, torch.Tensor], pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Detected inner-lip opening per frame in face-box units (B*T,) and its validity mask (B*T,)."""
    b, t = batch["lip_mask"].shape
    lips = torch.nan_to_num(batch["lips_px"]).reshape(b * t, -1, 2)
    box = torch.nan_to_num(batch["face_box"]).reshape(b * t, 4)
    side = torch.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]).clamp(min=1e-6)
    ok = batch["lip_mask"].reshape(-1).numpy() & (len(pairs) > 0)
    return _openings(lips, pairs) / side.numpy(), ok


def clip_mean_r(pred: np.ndarray, ref: np.ndarray, clip: np.ndarray) -> float | None:
    """Pearson r per clip (N,) series, averaged over the clips where it is defined, weighted by frames.

    Per clip, not pooled: a prediction that is constant within each clip (the mean baseline posed with
    each clip's identity) must not earn a correlation from differences between clips. None when no
    clip has a defined r.
    """
    rs, weights = [], []
    for c in np.unique(clip):
        sel = clip == c
        r = pearson_r(pred[sel], ref[sel])
        if np.isfinite(r):
            rs.append(r)
            weights.append(int(sel.sum()))
    return float(np.average(rs, weights=weights)) if rs else None


def _r(pred: list[np.ndarray], ref: list[np.ndarray], clip: list[np.ndarray],
       ok: list[np.ndarray] | None = None) -> float | None:
    if not pred:
        return None
    p, q, c = np.concatenate(pred), np.concatenate(ref), np.concatenate(clip)
    if ok is not None:
        keep = np.concatenate(ok)
        p, q, c = p[keep], q[keep], c[keep]
    return clip_mean_r(p, q, c)


def evaluate(checkpoint: Path, shard_dir: Path, geometry: FaceGeometry, split: str = "test", style: int = 0,
             batch_size: int = 16) -> dict[str, Any]:
    """Metrics of the model and both baselines on ``split`` (test, train or all) of ``shard_dir``."""
    if split not in SPLITS:
        raise ValueError(f"split {split!r} not one of {SPLITS}")
    ckpt = load_checkpoint(checkpoint)
    t, num_styles = ckpt.model.config.window, ckpt.model.config.num_styles
    if not 0 <= style < num_styles:
        raise ShardError(checkpoint, f"style {style} outside 0..{num_styles - 1}")
    in_split = [c for c in manifest_clips(shard_dir)[0] if split == "all" or c[3] == split]
    try:
        ds = ShardWindows(shard_dir, split, DataConfig(window=t, stride=t), speakers=ckpt.speakers,
                          unknown_style=style, lip_ids=geometry.mouth_ids)
    except ShardError as err:
        raise ShardError(shard_dir, _no_windows_message(split, t, len(in_split))) from err
    mean_e, mean_j, mean_frames = train_mean(shard_dir)
    pairs, det_pairs = geometry.opening_pairs(), geometry.opening_pairs(geometry.mouth_ids)
    rows: dict[str, list[dict[str, float]]] = {k: [] for k in PREDICTORS}
    opening: dict[str, list[np.ndarray]] = {k: [] for k in PREDICTORS}
    gt: dict[str, list[np.ndarray]] = {k: [] for k in PREDICTORS}  # tracked opening aligned with each
    det: dict[str, list[np.ndarray]] = {k: [] for k in PREDICTORS}  # detected opening aligned with each
    det_ok: dict[str, list[np.ndarray]] = {k: [] for k in PREDICTORS}
    clip_of: dict[str, list[np.ndarray]] = {k: [] for k in PREDICTORS}
    with torch.no_grad():
        for c, clip in enumerate(ds.clips):
            first, last = int(ds._offsets[c]), int(ds._offsets[c + 1])
            arrays = ds.clip_arrays(c)
            for b in range(first, last, batch_size):
                idx = range(b, min(last, b + batch_size))
                batch = default_collate([ds[i] for i in idx])
                pe, pj = ckpt.model(batch["mel"], one_hot(batch["style"], num_styles))
                n = pe.shape[0]
                nxt = [int(clip.starts[(i - first + 1) % (last - first)]) for i in idx]
                preds = {
                    "model": (pe, pj),
                    "mean": (torch.from_numpy(mean_e).expand(n, t, -1),
                             torch.from_numpy(mean_j).expand(n, t, -1)),
                    "shifted": (torch.from_numpy(np.stack([arrays["expression"][s:s + t] for s in nxt])),
                                torch.from_numpy(np.stack([arrays["pose_jaw"][s:s + t] for s in nxt]))),
                }
                gv = geometry.window_vertices(batch, batch["expression"], batch["pose_jaw"])
                gl = geometry.lips(gv)
                gt_open = _openings(gl, pairs)
                det_open, det_valid = _detected_openings(batch, det_pairs)
                for name, (e, j) in preds.items():
                    if name == "shifted" and last - first < 2:
                        continue
                    pv = geometry.window_vertices(batch, e, j)
                    pl = geometry.lips(pv)
                    opening[name].append(_openings(pl, pairs))
                    gt[name].append(gt_open)
                    det[name].append(det_open)
                    det_ok[name].append(det_valid)
                    clip_of[name].append(np.full(len(gt_open), c))
                    for w in range(n):
                        s = slice(w * t, (w + 1) * t)
                        rows[name].append(window_metrics(pl[s].numpy(), gl[s].numpy(), pv[s].numpy(),
                                                         gv[s].numpy()))
    result: dict[str, Any] = {"split": split, "clips": len(ds.clips), "windows": len(rows["model"]),
                              "frames": len(rows["model"]) * t, "window": t, "readings": READINGS,
                              "face_model": geometry.name, "lip_ids": [int(i) for i in geometry.lip_ids],
                              "mean_baseline_train_frames": mean_frames}
    for name in PREDICTORS:
        got = rows[name]
        summary: dict[str, float | int | None] = {
            k: (float(np.mean([w[k] for w in got])) if got else None) for k in (got[0] if got else {})}
        summary["mouth_open_r"] = _r(opening[name], gt[name], clip_of[name])
        summary["mouth_open_r_detected"] = _r(opening[name], det[name], clip_of[name], det_ok[name])
        summary["windows"] = len(got)
        result[name] = summary
    return result


METRIC_ROWS: tuple[tuple[str, str], ...] = (
               ("LDE", "paper, m"), ("LVE", "paper, m"), ("EDE", "paper, m"), ("EVE", "paper, m"),
               ("LDE_mm", "per-vertex mean, mm"), ("LVE_mm", "per-vertex mean, mm/frame"),
               ("EDE_mm", "per-vertex mean, mm"), ("EVE_mm", "per-vertex mean, mm/frame"),
               ("mouth_open_r", "Pearson r, predicted vs tracked opening"),
               ("mouth_open_r_detected", "Pearson r, predicted vs detected opening"))


def format_table(result: dict[str, Any]) -> list[str]:
    """The human-readable table of :func:`evaluate`'s result (model and baselines side by side)."""
    head = (f"split {result['split']}: {result['clips']} clips, {result['windows']} windows of "
            f"{result['window']} frames; face model {result['face_model']}")
    cols = ("model", "mean", "shifted")
    lines = [head, f"{'metric':<7} {'reading':<40} " + " ".join(f"{c:>12}" for c in cols)]
    for key, reading in METRIC_ROWS:
        vals = []
        for c in cols:
            v = result[c].get(key)
            vals.append(f"{'n/a':>12}" if v is None else f"{v:>12.6g}")
        lines.append(f"{key:<7} {reading:<40} " + " ".join(vals))
    lines.append(f"mean = train-set mean psi/jaw held still ({result['mean_baseline_train_frames']} train "
                 f"frames); shifted = ground truth one window later ({result['shifted']['windows']} windows)")
    return lines

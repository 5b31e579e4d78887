"""``hdtf3d evaluate``: the paper's metrics (§4.2) for a checkpoint next to two reference predictors.

Every clip is scored at its own frame rate on its own frames: the model runs at its rate (25 fps) over
the clip's audio and is interpolated to the clip's timestamps (:func:`hdtf3d.train.inference.predict_at`,
overlapping windows). The clip is cut into non-overlapping windows of T frames (paper: T = 12 at test
time; frames after the last full window, or in windows with unusable frames, are not scored). Three
predictions are scored on the same windows against the tracked psi/jaw, posed with the clip identity
(beta, neck, eyes shared by prediction and ground truth, so only psi and jaw differ):

- ``model``: the checkpoint (a clip of a training speaker uses that speaker's style, others ``style``,
  by default ``neutral``);
- ``mean``: the training set's mean psi and jaw held still, taken from the checkpoint (``train_mean``;
  the ``train`` split of SHARDS only for checkpoints older than that), so any folder can be scored:
  what a model that ignores the audio scores at best in the distance errors;
- ``shifted``: the clip's own ground truth one window later (window k scored with window k+1's psi/jaw,
  the last with the first): real, plausibly-moving lips at the wrong time. Clips with a single window
  have no such partner and are left out of this baseline only (its ``windows`` count says how many).

Every predictor reports both readings (see :mod:`hdtf3d.train.metrics`), ``mouth_open_r``: the
Pearson correlation, per clip over its scored frames (then averaged, weighted by frames), between
predicted and tracked inner-lip opening (mean distance of the paired inner upper/lower lip points of
the posed meshes), and ``mouth_open_r_detected``: the same against the opening of the detected
MediaPipe landmarks (face-box units, frames with landmarks), which does not depend on how well the
tracker's parameters fit them. ``lip_sync`` / ``lip_sync_detected``: the same correlations at lags
-5..5 clip frames (:mod:`hdtf3d.train.lipsync`): r at lag 0, the best r and its lag (> 0: the
prediction is late). None where undefined (the still mean baseline). The overall r and lip sync leave
out clips whose face does not articulate (``still_mouth_clips``; per clip ``articulation``, the detected
opening's p90 - p10 over the clip's detected landmarks, below ``min_articulation``: see
:mod:`hdtf3d.train.lipsync`); their distance and velocity errors count. ``per_clip`` lists every clip's
figures; ``postprocess``: the advance/smoothing/shrinkage the checkpoint applies (``hdtf3d calibrate``).

Speaker reference (``reference_s``): a speaker the checkpoint was not trained on has no stored mean
psi/jaw, and that mean (the resting mouth) is identity, which no audio carries. By default (auto) each
clip's first :data:`AUTO_REFERENCE_S` seconds are its speaker's reference when at least
:data:`AUTO_MIN_WINDOWS` windows are left after them: those frames are not scored, their mean tracked
psi/jaw replaces the style's stored mean in the model's output, and a fourth predictor ``ref_mean`` holds
that mean still (what the reference alone gives; the audio must add to it). Shorter clips, and every
clip of a model of absolute psi/jaw (``--preset paper``, which has no speaker mean to replace), are
scored without one (per clip ``reference_s`` 0). ``reference_s = 0`` scores every clip without a
reference (the paper's protocol); ``S > 0`` takes S seconds of every clip and skips clips with nothing
left after them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from hdtf3d.errors import ShardError
from hdtf3d.media.audio import load_audio
from hdtf3d.shards.reader import read_shard
from hdtf3d.train.checkpoints import Checkpoint, load_checkpoint
from hdtf3d.train.config import DataConfig
from hdtf3d.train.dataset import ShardWindows, manifest_clips, usable_frames
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.inference import NEUTRAL, predict_at, resolve_style, style_names
from hdtf3d.train.lipsync import MAX_LAG, MIN_ARTICULATION, articulates, lag_curve, summarise
from hdtf3d.train.metrics import pearson_r, window_metrics
from hdtf3d.train.offsets import Offsets, window_frames
from hdtf3d.train.postprocess import PostProcess

SPLITS = ("test", "train", "all")
PREDICTORS = ("model", "mean", "shifted")
AUTO_REFERENCE_S = 2.0  #: auto reference: a clip's first 2 s (50 frames at 25 fps) are its speaker's
AUTO_MIN_WINDOWS = 2  #: ...when at least this many scored windows are left after it (else none)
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


def _detected_openings(arrays: dict[str, np.ndarray], pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Detected inner-lip opening per frame in face-box units (N,) and its validity mask (N,)."""
    lips = torch.from_numpy(np.nan_to_num(arrays["lips_px"]))
    box = np.nan_to_num(arrays["face_box"])
    side = np.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]).clip(min=1e-6)
    ok = arrays["lip_mask"].astype(bool) & (len(pairs) > 0)
    return _openings(lips, pairs) / side, ok


def clip_mean_r(pred: np.ndarray, ref: np.ndarray, clip: np.ndarray, by_frames: bool = True) -> float | None:
    """Pearson r per clip (N,) series, averaged over the clips where it is defined, weighted by frames
    (``by_frames``) or each clip once.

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
            weights.append(int(sel.sum()) if by_frames else 1)
    return float(np.average(rs, weights=weights)) if rs else None


def _r(pred: list[np.ndarray], ref: list[np.ndarray], clip: list[np.ndarray]) -> float | None:
    if not pred:
        return None
    return clip_mean_r(np.concatenate(pred), np.concatenate(ref), np.concatenate(clip))


def baseline_mean(ckpt: Checkpoint, shard_dir: Path) -> tuple[np.ndarray, np.ndarray, int, str]:
    """The still-mean baseline's psi (50,), jaw (3,), frame count and source: the checkpoint's stored
    training mean, else (a checkpoint older than that) the train split of ``shard_dir``."""
    stats = Offsets.from_state(ckpt.state)
    if stats is not None:
        return stats.train_mean[:50], stats.train_mean[50:], stats.train_frames, "checkpoint"
    return (*train_mean(shard_dir), "shards")


def _posed(geometry: FaceGeometry, ident: dict[str, np.ndarray], expr: np.ndarray,
           jaw: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 50), (N, 3) with a clip identity -> (all vertices (N, V, 3), inner-lip points (N, K, 3))."""
    n, verts = len(expr), []
    for a in range(0, n, 512):
        m = min(n, a + 512) - a

        def rep(name: str, m: int = m) -> torch.Tensor:
            return torch.from_numpy(ident[name]).expand(m, -1)

        verts.append(geometry.vertices(rep("shape"), torch.from_numpy(np.nan_to_num(expr[a:a + m])),
                                       torch.from_numpy(np.nan_to_num(jaw[a:a + m])), rep("pose_neck"),
                                       rep("pose_eye_left"), rep("pose_eye_right")))
    v = torch.cat(verts)
    return v, geometry.lips(v)


def _shifted(arrays: dict[str, np.ndarray], starts: np.ndarray, t: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame psi/jaw where window k's frames hold window k+1's (the last the first's)."""
    e, j = arrays["expression"].copy(), arrays["pose_jaw"].copy()
    for k, s in enumerate(starts):
        nxt = int(starts[(k + 1) % len(starts)])
        e[s:s + t], j[s:s + t] = arrays["expression"][nxt:nxt + t], arrays["pose_jaw"][nxt:nxt + t]
    return e, j


def _still(e: np.ndarray, j: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.repeat(e[None], n, 0), np.repeat(j[None], n, 0)


def _reference(arrays: dict[str, np.ndarray], starts: np.ndarray, n: int, t: int, reference_s: float | None
               ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None, float] | None:
    """(scored window starts, the reference's mean (psi (50,), jaw (3,)) or None, seconds used) of one clip.

    ``None`` seconds = auto: :data:`AUTO_REFERENCE_S` when at least :data:`AUTO_MIN_WINDOWS` windows are
    left after it, else no reference. Returns None when a reference was asked for and cannot be had."""
    times = arrays["timestamp_s"]
    want = AUTO_REFERENCE_S if reference_s is None else reference_s
    if want <= 0:
        return starts, None, 0.0
    in_ref = window_frames(n, starts, t) & (times < times[0] + want)
    after = starts[times[starts] >= times[0] + want]
    enough = bool(in_ref.any()) and len(after) >= (AUTO_MIN_WINDOWS if reference_s is None else 1)
    if not enough:
        return (starts, None, 0.0) if reference_s is None else None
    return after, (arrays["expression"][in_ref].mean(0), arrays["pose_jaw"][in_ref].mean(0)), want


def score_clip(ckpt: Checkpoint, geometry: FaceGeometry, ds: ShardWindows, c: int,
               mean: tuple[np.ndarray, np.ndarray], reference_s: float | None = 0.0) -> dict[str, Any] | None:
    """Windows' metrics and opening series of every predictor on clip ``c`` of ``ds`` (its own rate).

    reference_s > 0: the clip's first ``reference_s`` seconds are its speaker's reference, not scored:
    their mean tracked psi/jaw is the model's offset and the ``ref_mean`` baseline; None: auto (see
    :func:`_reference`). None when a reference was asked for and the clip has no usable reference frame
    or no window after it."""
    clip, arrays, t = ds.clips[c], ds.clip_arrays(c), ckpt.model.config.window
    audio = load_audio(clip.wav_path)
    if audio is None:
        raise ShardError(clip.wav_path, "wav file has no audio samples")
    style, n, times = ds.style_of(clip), clip.num_frames, arrays["timestamp_s"]
    if reference_s is None and ckpt.model.config.target != "offset":
        reference_s = 0.0  # auto: a model of absolute psi/jaw has no speaker mean to replace
    got = _reference(arrays, clip.starts, n, t, reference_s)
    if got is None:
        return None
    starts, offset, used_s = got
    pe, pj = predict_at(ckpt, audio.samples, audio.sample_rate, times + ds.audio_shift_s(c), style, offset)
    preds = {"model": (pe, pj), "mean": _still(*mean, n)}
    if offset is not None:
        preds["ref_mean"] = _still(*offset, n)
    if len(starts) > 1:
        preds["shifted"] = _shifted(arrays, starts, t)
    ident = {k[3:]: v for k, v in arrays.items() if k.startswith("id_")}
    with torch.no_grad():
        gv, gl = _posed(geometry, ident, arrays["expression"], arrays["pose_jaw"])
        scored = window_frames(n, starts, t)
        gt_open = _openings(gl, geometry.opening_pairs())
        det_open, det_ok = _detected_openings(arrays, geometry.opening_pairs(geometry.mouth_ids))
        out: dict[str, Any] = {"clip": clip.clip_id, "speaker": clip.speaker, "reference_s": used_s,
                               "style": style_names(ckpt)[style],
                               "fps": round(1.0 / float(np.median(np.diff(arrays["timestamp_s"]))), 3),
                               "frames": int(scored.sum()), "windows": len(starts), "scored": scored,
                               "gt_open": gt_open, "det_open": det_open, "det_ok": det_ok & scored,
                               "articulation": clip.articulation}
        for name, (e, j) in preds.items():
            pv, pl = _posed(geometry, ident, e, j)
            rows = [window_metrics(pl[s:s + t].numpy(), gl[s:s + t].numpy(), pv[s:s + t].numpy(),
                                   gv[s:s + t].numpy()) for s in starts]
            out[name] = {"rows": rows, "open": _openings(pl, geometry.opening_pairs())}
    return out


def _clip_summary(clip: dict[str, Any], name: str) -> dict[str, Any]:
    """Per-clip figures of one predictor: metric means, opening r, lip sync."""
    got, scored = clip[name]["rows"], clip["scored"]
    summary: dict[str, Any] = {k: float(np.mean([w[k] for w in got])) for k in ("LDE_mm", "LVE_mm", "EDE_mm",
                                                                                    "EVE_mm")}
    op = clip[name]["open"]
    r = pearson_r(op[scored], clip["gt_open"][scored])
    det = clip["det_ok"]
    rd = pearson_r(op[det], clip["det_open"][det]) if det.sum() > 2 else np.nan
    summary["mouth_open_r"] = float(r) if np.isfinite(r) else None
    summary["mouth_open_r_detected"] = float(rd) if np.isfinite(rd) else None
    for ref, mask, key in (("gt_open", scored, "lip_sync"), ("det_open", det, "lip_sync_detected")):
        curve = lag_curve(op, clip[ref], mask)
        summary[key] = {k: v for k, v in summarise([curve]).items() if k != "r_by_lag"}
        clip[name].setdefault("curves", {})[key] = curve
    return summary


def evaluate(checkpoint: Path, shard_dir: Path, geometry: FaceGeometry, split: str = "test",
             style: str | int = NEUTRAL, reference_s: float | None = None) -> dict[str, Any]:
    """Metrics of the model and both baselines on ``split`` (test, train or all) of ``shard_dir``, overall
    and per clip, scored on every clip's own frames (see the module doc); ``reference_s``: see
    :func:`score_clip` (None: auto; 0: no reference, the paper's protocol)."""
    if split not in SPLITS:
        raise ValueError(f"split {split!r} not one of {SPLITS}")
    ckpt = load_checkpoint(checkpoint)
    if ckpt.trained_split == "all" and split == "test":  # its own folder's test clips were trained on
        raise ShardError(checkpoint, "was trained on every clip, test ones too (train --split all): it "
                                     "cannot score a test split; use a model of the train split (make "
                                     "proof's proof.pt), and this one on other folders (--split all)")
    t = ckpt.model.config.window
    unknown = resolve_style(ckpt, style)
    in_split = [c for c in manifest_clips(shard_dir)[0] if split == "all" or c[3] == split]
    try:
        ds = ShardWindows(shard_dir, split, DataConfig(window=t, stride=t, cache_clips=1),
                          speakers=ckpt.speakers, unknown_style=unknown, lip_ids=geometry.mouth_ids)
    except ShardError as err:
        raise ShardError(shard_dir, _no_windows_message(split, t, len(in_split))) from err
    mean_e, mean_j, mean_frames, mean_source = baseline_mean(ckpt, shard_dir)
    scored = [score_clip(ckpt, geometry, ds, c, (mean_e, mean_j), reference_s) for c in range(len(ds.clips))]
    clips = [c for c in scored if c is not None]
    if not clips:
        raise ShardError(shard_dir, f"no clip has a window after its {reference_s or 0:g} s reference")
    referenced = [c for c in clips if c["reference_s"] > 0]
    result: dict[str, Any] = {"split": split, "clips": len(clips),
                              "windows": sum(c["windows"] for c in clips),
                              "frames": sum(c["frames"] for c in clips), "window": t, "readings": READINGS,
                              "face_model": geometry.name, "lip_ids": [int(i) for i in geometry.lip_ids],
                              "mean_baseline_train_frames": mean_frames, "mean_baseline_source": mean_source,
                              "unseen_style": style_names(ckpt)[unknown], "max_lag_frames": MAX_LAG,
                              "reference_s": "auto" if reference_s is None else reference_s,
                              "referenced_clips": len(referenced),
                              "postprocess": PostProcess.from_state(ckpt.state).to_dict(),
                              "skipped_clips": [ds.clips[i].clip_id for i, c in enumerate(scored)
                                                if c is None]}
    per_clip: list[dict[str, Any]] = [{**{k: c[k] for k in ("clip", "speaker", "style", "fps", "frames",
                                                            "windows", "reference_s")},
                                       "articulation": c["articulation"],
                                       "lip_sync_scored": articulates(c["articulation"])} for c in clips]
    result["min_articulation"] = MIN_ARTICULATION
    result["still_mouth_clips"] = [c["clip"] for c in clips if not articulates(c["articulation"])]
    for name in (*PREDICTORS, *(["ref_mean"] if any("ref_mean" in c for c in clips) else [])):
        having = [(i, c) for i, c in enumerate(clips) if name in c]
        for i, c in having:
            per_clip[i][name] = _clip_summary(c, name)
        got = [w for _, c in having for w in c[name]["rows"]]
        summary: dict[str, Any] = {k: (float(np.mean([w[k] for w in got])) if got else None)
                                   for k in (got[0] if got else {})}
        sel = [c for _, c in having if articulates(c["articulation"])]  # lip sync: articulating clips
        summary["mouth_open_r"] = _r([c[name]["open"][c["scored"]] for c in sel],
                                     [c["gt_open"][c["scored"]] for c in sel],
                                     [np.full(int(c["scored"].sum()), i) for i, c in enumerate(sel)])
        summary["mouth_open_r_detected"] = _r([c[name]["open"][c["det_ok"]] for c in sel],
                                              [c["det_open"][c["det_ok"]] for c in sel],
                                              [np.full(int(c["det_ok"].sum()), i) for i, c in enumerate(sel)])
        for key in ("lip_sync", "lip_sync_detected"):
            summary[key] = summarise([c[name]["curves"][key] for c in sel]) if "mean" not in name else None
        summary["windows"] = len(got)
        result[name] = summary
    result["per_clip"] = per_clip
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
    cols = tuple(c for c in ("model", "mean", "shifted", "ref_mean") if c in result)
    lines = [head, f"{'metric':<7} {'reading':<40} " + " ".join(f"{c:>12}" for c in cols)]
    for key, reading in METRIC_ROWS:
        vals = []
        for c in cols:
            v = result[c].get(key)
            vals.append(f"{'n/a':>12}" if v is None else f"{v:>12.6g}")
        lines.append(f"{key:<7} {reading:<40} " + " ".join(vals))
    for key, what in (("lip_sync", "tracked"), ("lip_sync_detected", "detected")):
        vals = []
        for c in cols:
            ls = result[c].get(key)
            vals.append(f"{'n/a':>12}" if not ls or ls["r_best"] is None else
                        f"{ls['r_lag0']:>6.3f}/{ls['r_best']:.2f}@{ls['best_lag']:+d}".rjust(12))
        lines.append(f"{'sync':<7} {'r lag 0 / best r @ lag (frames), ' + what:<40} " + " ".join(vals))
    lines.append(f"mean = train-set mean psi/jaw held still ({result['mean_baseline_train_frames']} train "
                 f"frames, from the {result['mean_baseline_source']}); shifted = ground truth one window "
                 f"later ({result['shifted']['windows']} windows); unseen speakers use style "
                 f"'{result['unseen_style']}'")
    if result.get("still_mouth_clips"):
        lines.append(f"not in the overall r and sync (face does not articulate): "
                     f"{', '.join(result['still_mouth_clips'])}")
    return lines

"""``hdtf3d calibrate``: fit the post-processing (smoothing, shrinkage) on held-out training speakers.

The checkpoint must come from ``train --val-speakers K``: its ``val_speakers`` were left out of training,
so they stand in for unseen speakers without touching the test split. Their clips (train split of the
shard directory) are run with the neutral style, at their own frame rate, and scored on non-overlapping
windows of T frames like ``evaluate``. Over the grid:

1. advance (model frames, :data:`ADVANCE_GRID`): the one with the best mouth-opening r (lag 0, per clip,
   then averaged with each held-out clip counting once, :data:`CHOOSE_BY`: the aim is every unseen
   speaker, and frame weights let one long clip's own audio-video offset pick the advance for all)
   without smoothing or shrinkage: a network that lags the audio is put back in sync;
2. smoothing sigma (model frames, :data:`SMOOTH_GRID`): the one with the best mouth-opening r (the same
   per-clip mean) at that advance and shrink 1 (r barely depends on the shrink);
3. shrink (:data:`SHRINK_GRID`, at that advance and sigma): the one with the smallest
   ``LDE_mm / LDE_mm(still) + LVE_mm / LVE_mm(still)``, still = the training mean held still (what a
   shrink of 0 gives), so lip distance and velocity errors weigh alike.

The chosen :class:`~hdtf3d.train.postprocess.PostProcess` and the whole grid (``postprocess_fit``) are
written into a copy of the checkpoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from hdtf3d.errors import ShardError
from hdtf3d.media.audio import load_audio
from hdtf3d.train.checkpoints import Checkpoint, load_checkpoint, write_state
from hdtf3d.train.config import DataConfig
from hdtf3d.train.dataset import ShardWindows
from hdtf3d.train.evaluate import _openings, _posed, _still, baseline_mean, clip_mean_r
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.inference import NEUTRAL, predict_at, resolve_style
from hdtf3d.train.lipsync import articulates
from hdtf3d.train.metrics import window_metrics
from hdtf3d.train.offsets import window_frames
from hdtf3d.train.postprocess import STATE_KEY, PostProcess

SMOOTH_GRID: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0)  #: Gaussian sigma candidates, model frames
SHRINK_GRID: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)  #: shrink candidates (0 = the still mean)
ADVANCE_GRID: tuple[int, ...] = (-3, -2, -1, 0, 1, 2, 3)  #: advance candidates, model frames
CHOOSE_BY = "mouth_open_r_clip_mean"  #: the r that picks advance and sigma: per clip, each clip once


class _Clip:
    """One held-out clip: its posed ground truth and how to score a prediction against it."""

    def __init__(self, ckpt: Checkpoint, geometry: FaceGeometry, ds: ShardWindows, c: int) -> None:
        clip, self.arrays = ds.clips[c], ds.clip_arrays(c)
        audio = load_audio(clip.wav_path)
        if audio is None:
            raise ShardError(clip.wav_path, "wav file has no audio samples")
        self.audio, self.style, self.geometry = audio, ds.style_of(clip), geometry
        self.t, self.starts = ckpt.model.config.window, clip.starts
        self.times = self.arrays["timestamp_s"] + ds.audio_shift_s(c)  # in sync (align_audio) or as is
        self.ident = {k[3:]: v for k, v in self.arrays.items() if k.startswith("id_")}
        self.scored = window_frames(clip.num_frames, clip.starts, self.t)
        with torch.no_grad():
            self.gv, self.gl = _posed(geometry, self.ident, self.arrays["expression"],
                                      self.arrays["pose_jaw"])
        self.gt_open = _openings(self.gl, geometry.opening_pairs())
        self.articulates = articulates(clip.articulation)  # else its r is left out

    def score(self, expr: np.ndarray, jaw: np.ndarray) -> tuple[list[dict[str, float]], np.ndarray]:
        """(N, 50), (N, 3) -> per-window metrics and the (scored,) predicted opening."""
        with torch.no_grad():
            pv, pl = _posed(self.geometry, self.ident, expr, jaw)
        t = self.t
        rows = [window_metrics(pl[s:s + t].numpy(), self.gl[s:s + t].numpy(), pv[s:s + t].numpy(),
                               self.gv[s:s + t].numpy()) for s in self.starts]
        return rows, _openings(pl, self.geometry.opening_pairs())[self.scored]


def _summary(scores: list[tuple[list[dict[str, float]], np.ndarray]], clips: list[_Clip]) -> dict[str, Any]:
    """Distance errors over every clip; mouth r over the clips that articulate (as ``evaluate``)."""
    rows = [w for got, _ in scores for w in got]
    talk = [(o, c) for (_, o), c in zip(scores, clips, strict=True) if c.articulates]
    r: float | None = None
    r_clip: float | None = None
    if talk:
        opened = np.concatenate([o for o, _ in talk])
        tracked = np.concatenate([c.gt_open[c.scored] for _, c in talk])
        which = np.concatenate([np.full(int(c.scored.sum()), i) for i, (_, c) in enumerate(talk)])
        r, r_clip = clip_mean_r(opened, tracked, which), clip_mean_r(opened, tracked, which, by_frames=False)
    return {"LDE_mm": float(np.mean([w["LDE_mm"] for w in rows])),
            "LVE_mm": float(np.mean([w["LVE_mm"] for w in rows])),
            "mouth_open_r": r, "mouth_open_r_clip_mean": r_clip}


def fit_postprocess(ckpt: Checkpoint, shard_dir: Path, geometry: FaceGeometry,
                    smooth_grid: tuple[float, ...] = SMOOTH_GRID,
                    shrink_grid: tuple[float, ...] = SHRINK_GRID,
                    advance_grid: tuple[int, ...] = ADVANCE_GRID) -> tuple[PostProcess, dict[str, Any]]:
    """The post-processing chosen on the checkpoint's held-out speakers (module doc) and the grid record."""
    val = ckpt.state.get("val_speakers")
    if not val:
        raise ShardError(ckpt.path, "checkpoint has no held-out speakers to calibrate on: train it with "
                                    "--val-speakers K (and stage 2 --init from that run)")
    if ckpt.model.config.target != "offset":
        shrink_grid = (1.0,)
    t = ckpt.model.config.window
    ds = ShardWindows(shard_dir, "train", DataConfig(window=t, stride=t, cache_clips=1),
                      speakers=ckpt.speakers, unknown_style=resolve_style(ckpt, NEUTRAL),
                      lip_ids=geometry.mouth_ids, speaker_filter=(True, frozenset(val)),
                      align_audio=ckpt.model.config.align_audio)
    clips = [_Clip(ckpt, geometry, ds, c) for c in range(len(ds.clips))]
    if not any(c.articulates for c in clips):
        raise ShardError(shard_dir, f"no held-out clip of {', '.join(val)} articulates (a closed mouth over "
                                    "the sound: no lip sync to calibrate on): hold out other speakers "
                                    "(train --val-speakers K with another --seed)")
    mean_e, mean_j = baseline_mean(ckpt, shard_dir)[:2]
    still = _summary([c.score(*_still(mean_e, mean_j, len(c.scored))) for c in clips], clips)

    def run(post: PostProcess) -> list[tuple[np.ndarray, np.ndarray]]:
        return [predict_at(ckpt, c.audio.samples, c.audio.sample_rate, c.times, c.style,
                           post=post) for c in clips]

    def r_of(post: PostProcess) -> float | None:
        scores = [c.score(e, j) for c, (e, j) in zip(clips, run(post), strict=True)]
        return _summary(scores, clips)[CHOOSE_BY]

    lags = {k: r_of(PostProcess(advance_frames=k)) for k in advance_grid}
    ranked = {k: -np.inf if r is None else r for k, r in lags.items()}
    lag = max(ranked, key=lambda k: ranked[k])
    grid: list[dict[str, Any]] = []
    for sigma in smooth_grid:
        full = run(PostProcess(sigma, 1.0, lag))
        for s in shrink_grid:  # the shrink is linear after the offset: offset + s * (full - offset)
            scores = []
            for c, (e, j) in zip(clips, full, strict=True):
                off = ckpt.state["style_offsets"][c.style].numpy() if s != 1 else np.zeros(53, np.float32)
                scores.append(c.score(off[:50] + s * (e - off[:50]), off[50:] + s * (j - off[50:])))
            got = _summary(scores, clips)
            got["cost"] = got["LDE_mm"] / still["LDE_mm"] + got["LVE_mm"] / still["LVE_mm"]
            grid.append({"advance_frames": lag, "smooth_frames": sigma, "shrink": s, **got})
    at_one = [g for g in grid if g["shrink"] == max(shrink_grid)]
    sharpest = max(at_one, key=lambda g: -np.inf if g[CHOOSE_BY] is None else g[CHOOSE_BY])
    sigma = sharpest["smooth_frames"]
    best = min((g for g in grid if g["smooth_frames"] == sigma), key=lambda g: g["cost"])
    post = PostProcess(float(sigma), float(best["shrink"]), lag)
    chosen = {**post.to_dict(), **{k: best[k] for k in ("LDE_mm", "LVE_mm", "mouth_open_r", CHOOSE_BY)}}
    record = {"val_speakers": list(val), "clips": len(clips), "windows": sum(len(c.starts) for c in clips),
              "still_mouth_clips": [ds.clips[i].clip_id for i, c in enumerate(clips) if not c.articulates],
              "still": still, "r_by_advance": {str(k): v for k, v in lags.items()},
              "r_by_advance_is": CHOOSE_BY, "grid": grid,
              "chosen": chosen}
    return post, record


def calibrate(checkpoint: Path, shard_dir: Path, geometry: FaceGeometry, out: Path) -> dict[str, Any]:
    """Fit the post-processing of ``checkpoint`` and write the checkpoint with it to ``out``."""
    ckpt = load_checkpoint(checkpoint)
    post, record = fit_postprocess(ckpt, shard_dir, geometry)
    state = {**ckpt.state, STATE_KEY: post.to_dict(), "postprocess_fit": record}
    write_state(out, state)
    return {"out": str(out), STATE_KEY: post.to_dict(), **record}


def copy_postprocess(checkpoint: Path, source: Path, out: Path) -> dict[str, Any]:
    """Write ``checkpoint`` to ``out`` with the post-processing ``source`` was calibrated with.

    For a model refitted on every training speaker after calibrating an identical recipe with some of
    them held out (``make proof``): its own training speakers can no longer stand in for unseen ones, so
    it takes the held-out run's advance, smoothing and shrink. The record says where they came from."""
    ckpt, src = load_checkpoint(checkpoint), load_checkpoint(source)
    if STATE_KEY not in src.state:
        raise ShardError(source, "has no post-processing to copy: calibrate it first (hdtf3d calibrate)")
    mine, theirs = ckpt.model.config, src.model.config
    for field in ("target", "fps", "mel_norm", "window", "align_audio"):
        if getattr(mine, field) != getattr(theirs, field):
            raise ShardError(source, f"was trained with {field} {getattr(theirs, field)!r}, the checkpoint "
                                     f"with {getattr(mine, field)!r}: its post-processing does not apply")
    fit = dict(src.state.get("postprocess_fit") or {})
    fit["copied_from"] = {"checkpoint": str(source), "step": int(src.state.get("step", 0)),
                          "speakers": list(src.speakers)}
    state = {**ckpt.state, STATE_KEY: dict(src.state[STATE_KEY]), "postprocess_fit": fit}
    write_state(out, state)
    return {"out": str(out), STATE_KEY: dict(src.state[STATE_KEY]), **fit}


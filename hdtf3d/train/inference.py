"""Running a checkpoint on audio: styles (a speaker, an index or ``neutral``), offsets, windows, frame rate.

Styles: a checkpoint has one style code per training speaker and, when ``neutral_style`` (every
checkpoint this version writes), a last ``neutral`` code for speakers it never saw. Training replaces a
window's code by the neutral one with probability ``style_dropout`` (default 0.1), so the neutral code
learns the audio-driven motion shared by all training speakers; its offset is the training mean.

Offsets (``target = "offset"``): the network predicts psi/jaw minus its style's mean; the checkpoint
stores each training speaker's mean psi/jaw (usable frames on the model's grid) and, for the neutral
code, the mean over all training frames (``train_mean``, also the still-mean baseline of ``evaluate``).
An ``absolute`` checkpoint (the paper preset, older checkpoints) has zero offsets.

Windows: a sequence of N frames is cut into windows of the model's T frames every T/2 frames (the last
one ending at frame N); each frame's value is the average over the windows that hold it, weighted by
a triangle peaking at the window centre, so window edges neither jump nor freeze. N < T is edge-padded.

Post-processing: :func:`predict_at` smooths and shrinks the network's output when the checkpoint
stores a fitted ``postprocess`` (``hdtf3d calibrate``, :mod:`hdtf3d.train.postprocess`).

Frame rate: :func:`predict_at` runs the network on the model's grid (25 fps) over the requested times
and interpolates linearly back to them, so a 30 fps clip, or ``animate --fps 30``, gets the motion the
network learned at its own rate.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from hdtf3d.errors import ShardError
from hdtf3d.train.features import clip_mel, model_grid, resample_rows
from hdtf3d.train.model import AnimationNet, one_hot
from hdtf3d.train.postprocess import PostProcess, apply

if TYPE_CHECKING:
    from hdtf3d.train.checkpoints import Checkpoint

NEUTRAL = "neutral"


def resolve_style(ckpt: Checkpoint, style: str | int) -> int:
    """A style given as an index, a training speaker's name or ``neutral`` -> its code index."""
    n = ckpt.model.config.num_styles
    if isinstance(style, int) or str(style).isdigit():
        index = int(style)
        if not 0 <= index < n:
            raise ShardError(ckpt.path, f"style {index} outside 0..{n - 1}")
        return index
    if style == NEUTRAL:
        if not ckpt.model.config.neutral_style:
            raise ShardError(ckpt.path, "this checkpoint has no neutral style (trained before it existed): "
                                        "pass a style index or speaker")
        return n - 1
    if style in ckpt.speakers:
        return ckpt.speakers.index(str(style))
    raise ShardError(ckpt.path, f"style {style!r} is neither an index, '{NEUTRAL}' nor a training speaker")


def style_names(ckpt: Checkpoint) -> list[str]:
    """The name of every style code: the training speakers, then ``neutral`` when the model has it."""
    return [*ckpt.speakers, *([NEUTRAL] if ckpt.model.config.neutral_style else [])]


def predict_sequence(model: AnimationNet, mel: np.ndarray, style: int) -> tuple[np.ndarray, np.ndarray]:
    """mel windows (N, 16, 80) -> the network's raw expression (N, 50), jaw (N, 3) float32 (no offset),
    from overlapping windows averaged with triangular weights (module doc)."""
    t, n = model.config.window, mel.shape[0]
    if n < t:
        mel = np.concatenate([mel, np.repeat(mel[-1:], t - n, axis=0)])
    hop = max(1, t // 2)
    starts = list(range(0, len(mel) - t + 1, hop))
    if starts[-1] + t < len(mel):
        starts.append(len(mel) - t)
    x = torch.from_numpy(np.stack([mel[s:s + t] for s in starts]).astype(np.float32))
    style_code = one_hot(torch.full((len(starts),), style, dtype=torch.int64), model.config.num_styles)
    model.eval()
    with torch.no_grad():
        e, j = model(x, style_code)
    out = torch.cat([e, j], -1).numpy().astype(np.float64)
    tri = np.minimum(np.arange(t) + 1, t - np.arange(t)).astype(np.float64)
    acc, weight = np.zeros((len(mel), out.shape[-1])), np.zeros(len(mel))
    for k, s in enumerate(starts):
        acc[s:s + t] += out[k] * tri[:, None]
        weight[s:s + t] += tri
    values = (acc / weight[:, None]).astype(np.float32)[:n]
    return values[:, :e.shape[-1]], values[:, e.shape[-1]:]


def style_offset(ckpt: Checkpoint, style: int) -> tuple[np.ndarray, np.ndarray]:
    """The (50,) psi and (3,) jaw offset added to the network's output for a style code."""
    offsets, config = ckpt.state.get("style_offsets"), ckpt.model.config
    if config.target != "offset" or offsets is None:
        return np.zeros(config.n_expression, np.float32), np.zeros(config.n_jaw, np.float32)
    row = np.asarray(offsets, np.float32)[style]
    return row[:config.n_expression], row[config.n_expression:]


def predict_at(ckpt: Checkpoint, samples: np.ndarray, sample_rate: int, times: np.ndarray, style: int,
               offset: tuple[np.ndarray, np.ndarray] | None = None,
               post: PostProcess | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Audio (S,) and frame times (N,) s -> absolute expression (N, 50), jaw (N, 3) at those times.

    offset: the (50,) psi and (3,) jaw added to the network's output instead of the style's stored one
    (a speaker's own mean from reference frames; only for ``target = "offset"`` models).
    post: smoothing/shrinkage of the output on the model's grid (:mod:`hdtf3d.train.postprocess`;
    default: the checkpoint's stored ``postprocess``, identity when it has none)."""
    config = ckpt.model.config
    times = np.asarray(times, np.float64)
    grid = model_grid(times, config.fps)
    run_times = times if grid is None else grid
    mel = clip_mel(samples, sample_rate, run_times, config.mel_norm)
    outs = [predict_sequence(net, mel, style) for net in ckpt.networks]  # one, or an ensemble's members
    expr, jaw = (np.mean(part, axis=0).astype(np.float32) for part in zip(*outs, strict=True))
    post = PostProcess.from_state(ckpt.state) if post is None else post
    if not post.identity:
        if post.shrink != 1 and config.target != "offset":
            raise ShardError(ckpt.path, "shrinkage needs a model that predicts offsets ('offset')")
        both = apply(np.concatenate([expr, jaw], 1), post)
        expr, jaw = both[:, :expr.shape[1]], both[:, expr.shape[1]:]
    if offset is not None and config.target != "offset":
        raise ShardError(ckpt.path, "a reference offset needs a model that predicts offsets ('offset')")
    off_e, off_j = style_offset(ckpt, style) if offset is None else offset
    expr, jaw = expr + off_e, jaw + off_j
    if grid is not None:
        expr, jaw = resample_rows(grid, expr, times), resample_rows(grid, jaw, times)
    return expr.astype(np.float32), jaw.astype(np.float32)

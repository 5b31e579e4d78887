"""Per-style mean expression/jaw of a training set, stored in every checkpoint.

``style_offsets`` (S, 53): row k is the mean psi (50) and jaw (3) over the usable frames (those inside a
training window, on the model's grid) of speaker k; with a neutral code its row (the last) is the mean
over every training frame, ``train_mean``. ``train_frames`` counts those frames. The network of a
``target = "offset"`` model predicts psi/jaw minus its speaker's row (see :mod:`hdtf3d.train.inference`);
``evaluate``'s still-mean baseline holds ``train_mean`` still, so a folder without a train split can be
scored with the checkpoint alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from hdtf3d.errors import ShardError
from hdtf3d.train.dataset import ShardWindows


@dataclass(frozen=True)
class Offsets:
    """style_offsets (S, 53) float32, train_mean (53,) float32, train_frames."""

    style_offsets: np.ndarray
    train_mean: np.ndarray
    train_frames: int

    def to_state(self) -> dict[str, Any]:
        """The checkpoint keys (tensors, so ``torch.load(weights_only=True)`` reads them)."""
        return {"style_offsets": torch.from_numpy(self.style_offsets), "train_mean":
                torch.from_numpy(self.train_mean), "train_frames": int(self.train_frames)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Offsets | None:
        """The offsets of a checkpoint's state, None for a checkpoint written before they existed."""
        if state.get("train_mean") is None:
            return None
        table, mean = (np.asarray(state[k], np.float32) for k in ("style_offsets", "train_mean"))
        return cls(table, mean, int(state["train_frames"]))


def window_frames(num_frames: int, starts: np.ndarray, window: int) -> np.ndarray:
    """(N,) bool: frames inside at least one window starting at ``starts``."""
    cover = np.zeros(num_frames + 1, np.int64)
    np.add.at(cover, starts, 1)
    np.add.at(cover, np.minimum(starts + window, num_frames), -1)
    return np.cumsum(cover)[:num_frames] > 0


def compute_offsets(dataset: ShardWindows, neutral: bool) -> Offsets:
    """The offsets of a training dataset (its speakers in order, then the neutral row when ``neutral``)."""
    sums = np.zeros((len(dataset.speakers), 53))
    counts = np.zeros(len(dataset.speakers))
    for c, clip in enumerate(dataset.clips):
        if clip.speed != 1.0:  # a perturbed copy: the clip's own frames count once
            continue
        a = dataset.clip_arrays(c)
        keep = window_frames(clip.num_frames, clip.starts, dataset.config.window)
        rows = np.concatenate([a["expression"][keep], a["pose_jaw"][keep]], 1).astype(np.float64)
        k = dataset.style_of(clip)
        sums[k] += rows.sum(0)
        counts[k] += len(rows)
    if counts.sum() == 0:
        raise ShardError(dataset.shard_dir, "no usable training frame to take the mean expression from")
    train_mean = sums.sum(0) / counts.sum()
    per_style = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], train_mean)
    table = np.concatenate([per_style, train_mean[None]]) if neutral else per_style
    return Offsets(table.astype(np.float32), train_mean.astype(np.float32), int(counts.sum()))

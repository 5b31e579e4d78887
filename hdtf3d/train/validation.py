"""Early stopping on held-out training speakers: pick the step whose neutral-style mouth r is best.

``TrainConfig.val_speakers = K``: K of the train split's speakers (the sorted list shuffled with
``random.Random(seed)``, the first K) are left out of training; every ``val_every`` steps the model is run
on their clips with the neutral style (as an unseen speaker would be) and scored like ``evaluate``
(frame-weighted mean over clips of the Pearson r between predicted and tracked inner-lip opening, the
clips' own frames). The checkpoint of the best score is written as ``best.pt`` next to ``last.pt``;
the held-out speakers are stored in both (``val_speakers``) so a stage-2 ``--init`` leaves them out too.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np

from hdtf3d.errors import ShardError
from hdtf3d.train.config import DataConfig
from hdtf3d.train.dataset import ShardWindows, manifest_clips
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.lipsync import articulates
from hdtf3d.train.metrics import pearson_r
from hdtf3d.train.model import AnimationNet
from hdtf3d.train.offsets import Offsets


def choose_val_speakers(shard_dir: Path, count: int, seed: int) -> list[str]:
    """The ``count`` held-out speakers of the train split (seeded); at least one speaker must remain."""
    speakers = sorted({c[4] for c in manifest_clips(shard_dir)[0] if c[3] == "train"})
    if count >= len(speakers):
        raise ShardError(shard_dir, f"--val-speakers {count} leaves no training speaker ({len(speakers)})")
    order = list(speakers)
    random.Random(seed).shuffle(order)
    return sorted(order[:count])


class Validator:
    """Scores a model in training on the held-out speakers' clips (neutral style)."""

    def __init__(self, shard_dir: Path, speakers: list[str], val_speakers: list[str], geometry: FaceGeometry,
                 window: int, align_audio: bool = False) -> None:
        self.geometry = geometry
        self.ds = ShardWindows(shard_dir, "train", DataConfig(window=window, stride=window, cache_clips=64),
                               speakers=speakers, unknown_style=len(speakers), lip_ids=geometry.mouth_ids,
                               speaker_filter=(True, frozenset(val_speakers)), align_audio=align_audio)
        if not any(articulates(c.articulation) for c in self.ds.clips):
            raise ShardError(shard_dir, f"no clip of the held-out speakers {', '.join(val_speakers)} "
                                        "articulates (a closed mouth over the sound): no lip sync to pick "
                                        "best.pt by; hold out other speakers (--val-speakers K, another "
                                        "--seed)")

    def score(self, model: AnimationNet, speakers: list[str], stats: Offsets) -> float:
        """Frame-weighted mean per-clip mouth-opening r (NaN when no clip defines one)."""
        from hdtf3d.train.checkpoints import Checkpoint
        from hdtf3d.train.evaluate import score_clip

        ckpt = Checkpoint(model=model, speakers=speakers, state=stats.to_state())
        mean = (stats.train_mean[:50], stats.train_mean[50:])
        rs, weights = [], []
        was_training = model.training
        model.eval()
        try:
            for c in range(len(self.ds.clips)):
                out = score_clip(ckpt, self.geometry, self.ds, c, mean)
                if out is None or not articulates(out["articulation"]):  # a still mouth: no sync to score
                    continue
                sel = out["scored"]
                r = pearson_r(out["model"]["open"][sel], out["gt_open"][sel])
                if np.isfinite(r):
                    rs.append(r)
                    weights.append(int(sel.sum()))
        finally:
            model.train(was_training)
        return float(np.average(rs, weights=weights)) if rs else float("nan")

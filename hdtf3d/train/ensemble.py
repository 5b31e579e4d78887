"""``hdtf3d ensemble``: trainings of one recipe (other seeds) as one checkpoint whose output is their mean.

Seeds of the same recipe on the same few minutes of data differ a lot on unseen speakers (on the corpus's
test speakers mouth r 0.37 to 0.43 for three seeds); the mean of their outputs is steadier and better
than any of them (0.45; docs/training.md). The members must share everything but their weights: the
speakers and their stored means (same training data), the network configuration and the training
stage. The result is an ordinary checkpoint (``state["members"]``: the other networks' weights) that
evaluate, animate and calibrate read like any other; it is not resumable (no optimiser state).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from hdtf3d.checksums import sha256_file
from hdtf3d.errors import ShardError
from hdtf3d.train.checkpoints import load_checkpoint, write_state
from hdtf3d.train.postprocess import STATE_KEY

SHARED_STATE = ("style_offsets", "train_mean", "train_frames")  #: must be equal in every member


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and torch.equal(a, b)
    return bool(a == b)


def ensemble(paths: list[Path], out: Path) -> dict[str, Any]:
    """Write the checkpoint of the members ``paths`` (at least two) to ``out``; returns a summary."""
    if len(paths) < 2:
        raise ShardError(paths[0] if paths else None, "an ensemble needs at least two checkpoints")
    ckpts = [load_checkpoint(p) for p in paths]
    first = ckpts[0]
    for path, ck in zip(paths[1:], ckpts[1:], strict=True):
        if ck.members:
            raise ShardError(path, "is an ensemble already: list its members instead")
        if ck.model.config != first.model.config or ck.speakers != first.speakers:
            raise ShardError(path, f"another recipe than {paths[0]} (network or speakers differ)")
        for key in SHARED_STATE:
            if not _same(ck.state.get(key), first.state.get(key)):
                raise ShardError(path, f"trained on other data than {paths[0]} ('{key}' differs)")
    if first.members:
        raise ShardError(paths[0], "is an ensemble already: list its members instead")
    state = {k: v for k, v in first.state.items() if k not in ("optimizer", STATE_KEY, "postprocess_fit")}
    state["members"] = [ck.state["model"] for ck in ckpts[1:]]
    state["ensemble_of"] = [{"checkpoint": str(p), "sha256": sha256_file(p), "step": int(ck.state["step"]),
                             "seed": int((ck.state.get("train_config") or {}).get("seed", -1))}
                            for p, ck in zip(paths, ckpts, strict=True)]
    write_state(out, state)
    return {"out": str(out), "members": state["ensemble_of"]}

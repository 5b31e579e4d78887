"""Training checkpoints: write (atomic) and read (bounded, torch's allow-list unpickler) ``last.pt`` /
``best.pt``; the loaded :class:`Checkpoint` is what evaluate, inference, validation and animate use."""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from hdtf3d.array_files import MAX_CHECKPOINT_BYTES, check_zip_sizes
from hdtf3d.errors import ShardError
from hdtf3d.shards.writer import atomic_write_bytes
from hdtf3d.train.config import ModelConfig, TrainConfig
from hdtf3d.train.model import AnimationNet
from hdtf3d.train.offsets import Offsets

CHECKPOINT_FORMAT = "hdtf3d.train.checkpoint.v1"


@dataclass
class Checkpoint:
    """A loaded checkpoint: the network (eval mode), its style speakers and the raw state dict
    (``style_offsets`` (S, 53), ``train_mean`` (53,), ``train_frames``: see :mod:`hdtf3d.train.offsets`).

    ``members``: more networks of the same recipe (other seeds, :mod:`hdtf3d.train.ensemble`); inference
    averages the outputs of :attr:`networks`."""

    model: AnimationNet
    speakers: list[str]
    state: dict[str, Any]
    path: Path | None = None
    members: list[AnimationNet] = field(default_factory=list)

    @property
    def networks(self) -> list[AnimationNet]:
        """Every network whose outputs inference averages: the model, then the members."""
        return [self.model, *self.members]

    @property
    def trained_split(self) -> str:
        """The manifest split its run trained on (``TrainConfig.split``): "train" or "all" (an older
        checkpoint, from before the option: "train")."""
        return str((self.state.get("train_config") or {}).get("split", "train"))


def save_checkpoint(path: Path, model: AnimationNet, optimizer: torch.optim.Optimizer, step: int,
                    config: TrainConfig, speakers: list[str], stats: Offsets,
                    extra: dict[str, Any] | None = None) -> None:
    """Write a checkpoint atomically (temp file + fsync + rename); ``extra``: more state keys."""
    state = {
        "format": CHECKPOINT_FORMAT, "step": step, "model": model.state_dict(),
        "optimizer": optimizer.state_dict(), "model_config": model.config.to_dict(),
        "train_config": config.to_dict(), "speakers": speakers, "torch_rng": torch.get_rng_state(),
        **stats.to_state(), **(extra or {}),
    }
    write_state(path, state)


def write_state(path: Path, state: dict[str, Any]) -> None:
    """Write a checkpoint's state dict atomically (temp file + fsync + rename)."""
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint` (ShardError when unreadable or foreign)."""
    if zipfile.is_zipfile(path):  # declared sizes checked before torch allocates or inflates anything
        check_zip_sizes(path, MAX_CHECKPOINT_BYTES, ShardError)
    try:  # torch's allow-list unpickler: a file naming any other global is refused, nothing runs
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - UnpicklingError, RuntimeError, EOFError, ...: unreadable
        from hdtf3d.encoders.checkpoint import torch_load_reason

        reason = torch_load_reason(exc) if str(exc).strip() else "empty or truncated file"
        raise ShardError(path, f"cannot read checkpoint: {type(exc).__name__}: {reason}") from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ShardError(path, f"not an hdtf3d training checkpoint (expected format {CHECKPOINT_FORMAT})")
    config = ModelConfig.from_dict(state["model_config"])
    nets = []
    for weights in [state["model"], *state.get("members", [])]:
        net = AnimationNet(config)
        net.load_state_dict(weights)
        nets.append(net.eval())
    return Checkpoint(model=nets[0], speakers=list(state["speakers"]), state=state, path=Path(path),
                      members=nets[1:])

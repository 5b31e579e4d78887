"""Checkpoint-shaped fixtures: EMOCA key names and layout, miniature widths, Lightning-style files."""

from __future__ import annotations

import functools
import sys
import types
from pathlib import Path

import torch

from hdtf3d.encoders.code_layout import ExpressionPose
from hdtf3d.encoders.demo import calibrate_batchnorm
from hdtf3d.encoders.emoca import build_emoca
from hdtf3d.encoders.preprocess import calibration_batch, to_model_input


def emoca_key_names(outsize: int) -> set[str]:
    """EMOCA ResnetEncoder state_dict keys, written out from DECA's ResNet-50 layout (not our module)."""
    bn = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
    keys = {"encoder.conv1.weight"} | {f"encoder.bn1.{p}" for p in bn}
    for stage, blocks in enumerate((3, 4, 6, 3), start=1):
        for b in range(blocks):
            head = f"encoder.layer{stage}.{b}"
            for i in (1, 2, 3):
                keys |= {f"{head}.conv{i}.weight"} | {f"{head}.bn{i}.{p}" for p in bn}
            if b == 0:
                keys |= {f"{head}.downsample.0.weight"} | {f"{head}.downsample.1.{p}" for p in bn}
    return keys | {"layers.0.weight", "layers.0.bias", "layers.2.weight", "layers.2.bias"}


@functools.lru_cache(maxsize=8)
def _fake_state(pose: ExpressionPose, width: int, hidden: int, seed: int) -> dict[str, torch.Tensor]:
    """EMOCA-named state dict of calibrated (O(1) activations) miniature encoders, built once per args."""
    torch.manual_seed(seed)
    modules = build_emoca(pose, width, hidden)
    images = torch.from_numpy(to_model_input(calibration_batch(2, seed)))[:, :, ::2, ::2]  # 112² is enough
    calibrate_batchnorm(modules.coarse, images)
    calibrate_batchnorm(modules.expression, images)
    state = {f"deca.E_flame.{k}": v for k, v in modules.coarse.state_dict().items()}
    state |= {f"deca.E_expression.{k}": v for k, v in modules.expression.state_dict().items()}
    return state | {"deca.E_detail.layers.0.weight": torch.zeros(2, 2), "emonet_loss.bias": torch.zeros(3)}


def write_fake_checkpoint(
    path: Path, pose: ExpressionPose = "jaw", width: int = 8, hidden: int = 64, seed: int = 0,
    extra_hparams: object | None = None,
) -> dict[str, torch.Tensor]:  # fmt: skip
    """A Lightning-like ``.ckpt``: ``state_dict`` with ``deca.E_flame.*`` / ``deca.E_expression.*`` (and
    unrelated keys), plus hyper-parameters pickled as a class from a module that will not exist at load
    time (like OmegaConf's DictConfig), so ``weights_only=True`` refuses it. Returns the state dict."""
    state = dict(_fake_state(pose, width, hidden, seed))
    fake = types.ModuleType("fake_omegaconf")

    class DictConfig:  # stands in for omegaconf.DictConfig
        def __init__(self, content: dict[str, object]) -> None:
            self.content = content

    DictConfig.__module__ = "fake_omegaconf"
    DictConfig.__qualname__ = "DictConfig"
    fake.DictConfig = DictConfig  # type: ignore[attr-defined]
    sys.modules["fake_omegaconf"] = fake
    try:
        hparams = DictConfig({"model": {"deca_class": "ExpDECA", "exp_deca_jaw_pose": pose == "jaw"}})
        torch.save({"state_dict": state, "hyper_parameters": hparams, "extra": extra_hparams,
                    "pytorch-lightning_version": "1.4.9", "epoch": 3}, path)  # fmt: skip
    finally:
        del sys.modules["fake_omegaconf"]
    return state

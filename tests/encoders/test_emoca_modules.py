"""ResNet-50 / EMOCA module structure and strict loading of checkpoint-shaped state dicts."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from hdtf3d.encoders.checkpoint import load_emoca
from hdtf3d.encoders.code_layout import N_COARSE, infer_expression_pose
from hdtf3d.encoders.emoca import ResnetRegressor, build_emoca
from hdtf3d.encoders.resnet import ResNet50
from hdtf3d.errors import AssetError

from .fixtures import emoca_key_names, write_fake_checkpoint

# torchvision's resnet50 has 25,557,032 parameters; minus its fc (2048*1000 + 1000) = 23,508,032
RESNET50_BACKBONE_PARAMS = 25_557_032 - (2048 * 1000 + 1000)


def test_resnet50_parameter_count_matches_standard_backbone() -> None:
    model = ResNet50()
    assert sum(p.numel() for p in model.parameters()) == RESNET50_BACKBONE_PARAMS
    assert model.feature_size == 2048


def test_full_size_state_dict_names_and_shapes_match_emoca() -> None:
    coarse = ResnetRegressor(N_COARSE)
    state = coarse.state_dict()
    assert set(state) == emoca_key_names(N_COARSE)
    assert state["layers.0.weight"].shape == (1024, 2048)
    assert state["layers.2.weight"].shape == (236, 1024)
    assert state["encoder.layer4.0.downsample.0.weight"].shape == (2048, 1024, 1, 1)
    # a state dict built from EMOCA's names/shapes (values from another instance) loads strictly
    fresh = ResnetRegressor(N_COARSE).state_dict()
    other = {k: torch.randn_like(v.float()).to(v.dtype) for k, v in fresh.items()}
    coarse.load_state_dict(other, strict=True)
    assert torch.equal(coarse.state_dict()["layers.2.bias"], other["layers.2.bias"])


def test_forward_shapes() -> None:
    modules = build_emoca("jaw", width=8, hidden=32)
    coarse, expression = modules.named()
    x = torch.rand(2, 3, 64, 64)  # the global pool makes the head size-independent
    with torch.no_grad():
        outs = dict(zip(coarse.names, coarse(x), strict=True))
        exp_outs = dict(zip(expression.names, expression(x), strict=True))
    sizes = {k: v.shape[1] for k, v in outs.items()}
    assert sizes == {"shape": 100, "albedo": 50, "expression": 50, "pose_global": 3, "pose_jaw": 3,
                     "cam_weak": 3, "light_sh": 27}  # fmt: skip
    assert {k: v.shape for k, v in exp_outs.items()} == {"expression": (2, 50), "pose_jaw": (2, 3)}


@pytest.mark.parametrize(("outsize", "prefer", "expected"), [
    (50, None, "none"), (53, None, "jaw"), (53, "global", "global"), (56, None, "global_jaw")])  # fmt: skip
def test_infer_expression_pose(outsize: int, prefer: str | None, expected: str) -> None:
    assert infer_expression_pose(outsize, prefer) == expected  # type: ignore[arg-type]


def test_infer_expression_pose_rejects_other_sizes() -> None:
    with pytest.raises(ValueError, match="50, 53 or 56"):
        infer_expression_pose(51)


@pytest.mark.parametrize("pose", ["jaw", "none", "global_jaw"])
def test_load_lightning_checkpoint_strict(tmp_path: Path, pose: str) -> None:
    ckpt = tmp_path / "emoca.ckpt"
    state = write_fake_checkpoint(ckpt, pose=pose)  # type: ignore[arg-type]
    modules = load_emoca(ckpt)
    assert modules.expression_pose == pose
    for name, module in (("E_flame", modules.coarse), ("E_expression", modules.expression)):
        for key, value in module.state_dict().items():
            assert torch.equal(value, state[f"deca.{name}.{key}"]), key


def test_checkpoint_pickled_code_is_not_run(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self) -> tuple[object, tuple[str]]:
            return (os.system, (f"touch {marker}",))

    ckpt = tmp_path / "evil.ckpt"
    write_fake_checkpoint(ckpt, extra_hparams=Evil())
    load_emoca(ckpt)
    assert not marker.exists()


def test_wrong_shapes_and_missing_keys_are_asset_errors(tmp_path: Path) -> None:
    ckpt = tmp_path / "bad.ckpt"
    state = write_fake_checkpoint(ckpt)
    del state["deca.E_expression.layers.2.bias"]
    torch.save({"state_dict": state}, ckpt)
    with pytest.raises(AssetError, match="E_expression"):
        load_emoca(ckpt)
    torch.save({"state_dict": {k: v for k, v in state.items() if "E_flame" not in k}}, ckpt)
    with pytest.raises(AssetError, match="E_flame.encoder.conv1.weight"):
        load_emoca(ckpt)
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(AssetError, match="not a readable PyTorch checkpoint"):
        load_emoca(tmp_path / "junk.ckpt")


def test_checkpoint_with_pickled_dict_and_list_subclasses(tmp_path: Path) -> None:
    """Lightning pickles hparams as AttributeDict (a dict subclass); configs hold defaultdicts and list
    subclasses: the fallback unpickler must take their items (it once failed on item assignment)."""
    import collections
    import sys
    import types

    fake = types.ModuleType("fake_lightning_parsing")

    class AttributeDict(dict):  # stands in for pytorch_lightning.utilities.parsing.AttributeDict
        pass

    class ListConfig(list):  # stands in for omegaconf.ListConfig
        pass

    for cls in (AttributeDict, ListConfig):
        cls.__module__, cls.__qualname__ = fake.__name__, cls.__name__
        setattr(fake, cls.__name__, cls)
    sys.modules[fake.__name__] = fake
    try:
        extra = {"hp": AttributeDict(lr=1e-4, layers=ListConfig([1, 2])),
                 "counts": collections.defaultdict(list, {"a": [1]})}  # fmt: skip
        ckpt = tmp_path / "subclasses.ckpt"
        state = write_fake_checkpoint(ckpt, extra_hparams=extra)
    finally:
        del sys.modules[fake.__name__]
    modules = load_emoca(ckpt)
    assert torch.equal(modules.coarse.state_dict()["layers.2.bias"], state["deca.E_flame.layers.2.bias"])

"""Checkpoint -> ONNX export parity, demo encoders (determinism, magnitudes) and the ORT runtime."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from hdtf3d.assets.registry import sha256_file
from hdtf3d.encoders.demo import DEMO_NOTE, build_demo_encoders, build_demo_modules, demo_output_stats
from hdtf3d.encoders.export import PARITY_TOL, export_emoca
from hdtf3d.encoders.preprocess import calibration_batch
from hdtf3d.encoders.runtime import EmocaEncoders, EncoderConfig, choose_providers
from hdtf3d.errors import AssetError, MissingDependencyError
from hdtf3d.types import EncoderCrops

from .fixtures import write_fake_checkpoint


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo_encoders")
    build_demo_encoders(out, seed=0, width=8)
    return out


def _crops(count: int, seed: int) -> EncoderCrops:
    return EncoderCrops(calibration_batch(count, seed), np.zeros((count, 2, 3)), np.ones(count, bool))


def test_export_emoca_parity_and_manifest(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ckpt = tmp_path / "deca-epoch=03.ckpt"
    write_fake_checkpoint(ckpt, pose="jaw")
    entries = export_emoca(ckpt, tmp_path / "out")
    printed = capsys.readouterr().out
    assert "encoder_coarse: onnxruntime vs torch max abs diff" in printed
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())["assets"]
    for asset_id in ("encoder_coarse", "encoder_expression"):
        entry = manifest[asset_id]
        assert entry == entries[asset_id]
        assert entry["parity_max_abs_diff"] <= PARITY_TOL
        assert entry["sha256"] == sha256_file(tmp_path / "out" / entry["file"])
        assert entry["demo"] is False and entry["source_sha256"] == sha256_file(ckpt)
    model = onnx.load(str(tmp_path / "out" / "emoca_expression.onnx"))
    assert [o.name for o in model.graph.output] == ["expression", "pose_jaw"]
    assert model.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"
    assert model.opset_import[0].version >= 17


def test_demo_weights_deterministic() -> None:
    first, second = build_demo_modules(seed=3, width=4), build_demo_modules(seed=3, width=4)
    for a, b in zip(first, second, strict=True):
        sa, sb = a.state_dict(), b.state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    other = build_demo_modules(seed=4, width=4)[0].state_dict()
    assert not torch.equal(other["layers.2.weight"], first[0].state_dict()["layers.2.weight"])


def test_demo_encoders_labelled_and_plausible(demo_dir: Path) -> None:
    onnx_file = demo_dir / "demo_emoca_coarse.onnx"
    meta = {p.key: p.value for p in onnx.load(str(onnx_file), load_external_data=False).metadata_props}
    assert meta["hdtf3d.note"] == DEMO_NOTE and meta["hdtf3d.demo"] == "true"
    stats = demo_output_stats(demo_dir / "demo_emoca_coarse.onnx", count=6, seed=5)  # unseen images
    assert stats["expression"][1] < 0.5 and stats["pose_jaw"][1] < 0.1
    assert 8.0 < stats["cam_weak"][1] < 10.0
    manifest = json.loads((demo_dir / "manifest.json").read_text())["assets"]
    assert manifest["encoder_coarse"]["sha256"] == sha256_file(onnx_file)
    assert manifest["encoder_coarse"]["demo"] is True


def test_runtime_runs_batches_and_merges_codes(demo_dir: Path) -> None:
    encoders = EmocaEncoders(
        demo_dir / "demo_emoca_coarse.onnx", demo_dir / "demo_emoca_expression.onnx",
        EncoderConfig(batch_size=2, threads=1, precision="fp32"),
    )  # fmt: skip
    assert encoders.is_demo and encoders.providers == ["CPUExecutionProvider"]
    crops = _crops(5, 3)
    valid = np.array([True, True, False, True, True])
    codes = encoders.run(EncoderCrops(crops.images, crops.affine, valid))
    assert codes.shape.shape == (5, 100) and codes.expression.shape == (5, 50)
    assert codes.light_sh.shape == (5, 27) and codes.pose_jaw.shape == (5, 3)
    assert np.isnan(codes.cam_weak[2]).all() and np.isfinite(codes.cam_weak[valid]).all()
    assert 8.0 < float(np.nanmedian(codes.cam_weak[:, 0])) < 10.0
    # E_e replaces E_c's expression and jaw; E_c's expression is kept as expression_coarse
    assert not np.allclose(codes.expression[valid], codes.expression_coarse[valid])
    batch_of_one = encoders.run(EncoderCrops(crops.images[:1], crops.affine[:1], valid[:1]))
    np.testing.assert_allclose(batch_of_one.pose_jaw[0], codes.pose_jaw[0], atol=1e-5)


def test_runtime_errors(tmp_path: Path, demo_dir: Path) -> None:
    with pytest.raises(AssetError, match="missing"):
        EmocaEncoders(tmp_path / "nope.onnx", tmp_path / "nope.onnx")
    (tmp_path / "bad.onnx").write_bytes(b"garbage")
    with pytest.raises(AssetError, match="not a loadable ONNX"):
        EmocaEncoders(tmp_path / "bad.onnx", demo_dir / "demo_emoca_expression.onnx")
    with pytest.raises(AssetError, match="unexpected encoder signature"):  # swapped files
        EmocaEncoders(demo_dir / "demo_emoca_expression.onnx", demo_dir / "demo_emoca_coarse.onnx")
    with pytest.raises(MissingDependencyError, match="onnxruntime-gpu"):
        choose_providers(EncoderConfig(device="cuda"), ["CPUExecutionProvider"])
    assert choose_providers(EncoderConfig(), ["CUDAExecutionProvider", "CPUExecutionProvider"])[0] == (
        "CUDAExecutionProvider"
    )

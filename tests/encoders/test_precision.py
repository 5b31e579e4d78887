"""Encoder precisions: the auto decision, OpenVINO bf16, int8 QDQ build, fp16 conversion, parity records."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest

from hdtf3d.encoders import parity
from hdtf3d.encoders.demo import build_demo_encoders
from hdtf3d.encoders.int8 import build_int8, int8_path, int8_problem, read_sidecar, sidecar_path
from hdtf3d.encoders.precision import Machine, auto_candidates, cpu_flags, openvino_available, unusable_reason
from hdtf3d.encoders.preprocess import calibration_batch
from hdtf3d.encoders.runtime import EmocaEncoders, EncoderConfig, plan_precision
from hdtf3d.errors import HDTF3DError, MissingDependencyError
from hdtf3d.types import EncoderCrops

CPU_ONLY = ("CPUExecutionProvider",)
AMX = Machine(frozenset({"amx_bf16", "amx_int8", "avx512_vnni"}), CPU_ONLY, True)
AVX2 = Machine(frozenset({"avx", "avx2", "fma"}), CPU_ONLY, True)  # int8 tried (1.66x fp32 per image there)
OLD_CPU = Machine(frozenset({"sse4_2"}), CPU_ONLY, True)
BF16_HERE = openvino_available() and bool(cpu_flags() & {"amx_bf16", "avx512_bf16"})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Miniature (width 8) demo encoders with the real EMOCA layout, in their own folder."""
    out = tmp_path_factory.mktemp("tiny_encoders")
    build_demo_encoders(out, seed=0, width=8)
    return {"coarse": out / "demo_emoca_coarse.onnx", "expression": out / "demo_emoca_expression.onnx"}


@pytest.fixture(autouse=True)
def _own_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.getbasetemp() / "xdg_cache"))


def _crops(count: int, seed: int) -> EncoderCrops:
    return EncoderCrops(calibration_batch(count, seed), np.zeros((count, 2, 3)), np.ones(count, bool))


def test_reasons_name_the_missing_piece() -> None:
    assert unusable_reason("fp32", OLD_CPU, "auto", None) is None
    assert "bf16 instructions" in str(unusable_reason("bf16", OLD_CPU, "auto", None))
    no_ov = Machine(AMX.flags, CPU_ONLY, False)
    assert "pip install openvino" in str(unusable_reason("bf16", no_ov, "auto", None))
    assert "onnxruntime-gpu" in str(unusable_reason("fp16", AMX, "auto", None))
    assert "GPU only" in str(unusable_reason("fp16", AMX, "cpu", None))
    assert unusable_reason("int8", AMX, "auto", "x: int8 model not built") == "x: int8 model not built"
    assert [p for p, why in auto_candidates(AMX, "auto") if not why] == ["int8", "bf16"]
    assert "no fast int8 instructions" in dict(auto_candidates(OLD_CPU, "auto"))["int8"]
    assert [p for p, why in auto_candidates(AVX2, "auto") if not why] == ["int8", "bf16"]
    gpu = Machine(frozenset(), ("CUDAExecutionProvider", "CPUExecutionProvider"), False)
    assert auto_candidates(gpu, "auto") == [("fp16", "")]
    assert [p for p, _ in auto_candidates(gpu, "cpu")] == ["int8", "bf16"]


def test_auto_on_an_old_cpu_is_fp32_and_says_why(tiny: dict[str, Path]) -> None:
    plan = plan_precision(EncoderConfig(), tiny["coarse"], tiny["expression"], OLD_CPU)
    assert plan.precision == "fp32" and plan.runtime == "onnxruntime" and plan.parity is None
    assert "no fast int8 instructions" in plan.reason and "no bf16 instructions" in plan.reason
    avx2 = plan_precision(EncoderConfig(), tiny["coarse"], tiny["expression"], AVX2)  # int8 tried, not built
    assert avx2.precision == "fp32" and "int8 model not built; fix: hdtf3d assets build-int8" in avx2.reason
    with pytest.raises(HDTF3DError, match="--precision bf16: this CPU has no bf16"):
        plan_precision(EncoderConfig(precision="bf16"), tiny["coarse"], tiny["expression"], OLD_CPU)
    with pytest.raises(MissingDependencyError, match="onnxruntime-gpu"):
        plan_precision(EncoderConfig(precision="fp16"), tiny["coarse"], tiny["expression"], OLD_CPU)
    with pytest.raises(HDTF3DError, match="int8 model not built; fix: hdtf3d assets build-int8"):
        plan_precision(EncoderConfig(precision="int8"), tiny["coarse"], tiny["expression"], AMX)


def test_parity_figures_on_known_errors() -> None:
    ref = {"e": {"a": np.array([[1.0, 2.0], [3.0, 4.0]]), "b": np.ones((2, 3))}}
    fast = {"e": {"a": ref["e"]["a"] + np.array([[0.1, 0.0], [0.1, 0.0]]), "b": np.ones((2, 3))}}
    out = parity.compare(ref, fast)
    assert out["e/a"]["rel_rms"] == pytest.approx(np.sqrt(0.02 / 4) / np.sqrt(30 / 4))
    assert out["e/a"]["err_over_spread"] == pytest.approx(0.5 * (0.1 / 1.0 + 0.0))
    assert out["e/a"]["max_abs"] == pytest.approx(0.1)
    assert out["e/b"] == {"rel_rms": 0.0, "err_over_spread": 0.0, "max_abs": 0.0}
    summary = parity.summarise({"outputs": out}, tolerance=0.01)
    assert summary["worst_output"] == "e/a" and summary["within_tolerance"] is False


@pytest.mark.skipif(not BF16_HERE, reason="needs OpenVINO and a CPU with AMX-BF16 / AVX512-BF16")
def test_bf16_runs_deterministically_and_records_parity(tiny: dict[str, Path]) -> None:
    config = EncoderConfig(batch_size=4, threads=2, precision="bf16")
    enc = EmocaEncoders(tiny["coarse"], tiny["expression"], config)
    assert enc.plan.runtime == "openvino" and enc.providers == ["openvino:CPU"] and enc.is_demo
    record = enc.plan.parity
    assert record is not None and len(record["crops"]["frames"]) == 32
    assert all(f % 2 == 1 for f in record["crops"]["frames"])  # parity frames: odd, calibration: even
    assert set(record["outputs"]) >= {"coarse/shape", "coarse/cam_weak", "expression/expression"}
    assert all(np.isfinite(v["rel_rms"]) and v["max_abs"] >= 0 for v in record["outputs"].values())
    assert len(list(parity.parity_dir().glob("*.json"))) >= 1
    crops = _crops(7, 1)
    a = enc.run(crops)
    b = EmocaEncoders(tiny["coarse"], tiny["expression"], config).run(crops)
    one = enc.run(EncoderCrops(crops.images[3:4], crops.affine[3:4], crops.valid[3:4]))
    assert np.array_equal(a.shape, b.shape) and np.array_equal(a.expression, b.expression)
    assert np.array_equal(one.expression[0], a.expression[3])  # batch composition does not matter
    ref = EmocaEncoders(tiny["coarse"], tiny["expression"], EncoderConfig(precision="fp32")).run(crops)
    assert not np.array_equal(ref.shape, a.shape)  # really ran in bf16
    np.testing.assert_allclose(a.cam_weak[:, 0], ref.cam_weak[:, 0], rtol=0.02)  # bf16: 8-bit mantissa


def test_int8_build_is_reproducible_and_checked(tiny: dict[str, Path], tmp_path: Path) -> None:
    fp32 = tmp_path / "coarse.onnx"
    shutil.copy(tiny["coarse"], fp32)
    assert "not built" in str(int8_problem(fp32))
    out = build_int8(fp32)
    assert out == int8_path(fp32) and int8_problem(fp32) is None
    first = read_sidecar(fp32)
    assert first is not None and first["calibration"]["clip"] == "hdtf_RD_Radio34_000.mp4"
    assert len(first["calibration"]["frames"]) == 64 and all(
        f % 2 == 0 for f in first["calibration"]["frames"]
    )
    build_int8(fp32)
    assert read_sidecar(fp32)["sha256"] == first["sha256"]  # type: ignore[index]
    graph = onnx.load(str(out)).graph
    assert {"QuantizeLinear", "DequantizeLinear"} <= {n.op_type for n in graph.node}
    made_by = {o: n for n in graph.node for o in n.output}
    convs = [n for n in graph.node if n.op_type == "Conv"]
    fed_by = [made_by[i].op_type if i in made_by else "graph input" for i in convs[0].input]
    assert "DequantizeLinear" not in fed_by  # the stem runs in fp32 (mixed precision)
    assert all(made_by[i].op_type == "DequantizeLinear" for i in convs[1].input[:2])  # the backbone: int8
    sidecar = json.loads(sidecar_path(fp32).read_text())
    older = {**sidecar, "format": "hdtf3d-int8/1"}  # built by the recipe before the fp32 stem
    sidecar_path(fp32).write_text(json.dumps(older))
    assert "built by another hdtf3d version (hdtf3d-int8/1" in str(int8_problem(fp32))
    sidecar["sha256"] = "0" * 64
    sidecar_path(fp32).write_text(json.dumps(sidecar))
    assert "corrupt" in str(int8_problem(fp32))
    fp32.write_bytes(fp32.read_bytes() + b"\0")  # a different fp32 file
    assert "another version" in str(int8_problem(fp32))


def test_fp16_conversion_keeps_float32_io(tiny: dict[str, Path]) -> None:
    """The CUDA fp16 path's model conversion, checked on the CPU (the CUDA provider is untested here)."""
    import onnxruntime as ort

    from hdtf3d.encoders.backends import _fp16_model_bytes, open_onnxruntime

    blob = _fp16_model_bytes(tiny["expression"])
    model = onnx.load_from_string(blob)
    f32, f16 = onnx.TensorProto.FLOAT, onnx.TensorProto.FLOAT16
    assert all(v.type.tensor_type.elem_type == f32 for v in [*model.graph.input, *model.graph.output])
    assert sum(t.data_type == f16 for t in model.graph.initializer) > 10
    x = np.ascontiguousarray(calibration_batch(2, 3).transpose(0, 3, 1, 2))
    ref = ort.InferenceSession(str(tiny["expression"]), providers=["CPUExecutionProvider"]).run(
        None, {"image": x}
    )
    got = ort.InferenceSession(blob, providers=["CPUExecutionProvider"]).run(None, {"image": x})
    assert got[0].dtype == np.float32 and not np.array_equal(got[0], ref[0])
    assert np.abs(got[0] - ref[0]).max() < 0.02 * np.abs(ref[0]).max()
    with pytest.raises(MissingDependencyError, match="onnxruntime-gpu"):
        open_onnxruntime(tiny["expression"], ["CPUExecutionProvider"], 1, {"expression"}, fp16=True)

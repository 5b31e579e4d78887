"""OpenVINO gives the same bits on 1, 2 and 8 threads (docs/determinism.md): why the config hash records
no thread count. f32 and int8 always; bf16 where the CPU has bf16 instructions (AMX / AVX512-BF16).
oneDNN documents identical bits for a fixed thread count only, so this is measured, not assumed.
onnxruntime CPU fp32 is covered end to end by tests/pipelines/test_determinism.py (1, 2, 8 threads).
And across instruction sets: OpenVINO capped to SSE4.1 stays within the cross-ISA tolerance.
The demo expression encoder (a full ResNet-50) on one seeded crop.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from hdtf3d.encoders.backends import EncoderSession, open_openvino
from hdtf3d.encoders.precision import BF16_FLAGS, cpu_flags

ENCODERS = Path(__file__).resolve().parents[2] / "hdtf3d" / "assets" / "demo" / "encoders"
FP32 = ENCODERS / "demo_emoca_expression.onnx"
INT8 = ENCODERS / "demo_emoca_expression.int8.onnx"

Opener = Callable[[int], EncoderSession]
BACKENDS: dict[str, tuple[Path, Opener]] = {
    "openvino-f32": (FP32, lambda t: open_openvino(FP32, "fp32", t, set())),
    "openvino-int8": (INT8, lambda t: open_openvino(INT8, "int8", t, set())),
    "openvino-bf16": (FP32, lambda t: open_openvino(FP32, "bf16", t, set())),
}


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_encoder_bits_do_not_depend_on_thread_count(backend: str) -> None:
    path, opener = BACKENDS[backend]
    if not path.is_file():
        pytest.skip(f"{path.name} not built: run .venv/bin/hdtf3d assets build-demo --encoders-only "
                    "and hdtf3d assets build-int8 (make setup does)")  # fmt: skip
    if backend == "openvino-bf16" and not set(cpu_flags()) & set(BF16_FLAGS):
        pytest.skip("this CPU has no bf16 instructions: OpenVINO would not run bf16 kernels")
    crops = np.random.default_rng(0).random((1, 3, 224, 224), dtype=np.float32)
    one = opener(1)
    ref = one._run(crops)
    assert all(np.isfinite(o).all() for o in ref)
    for threads in (2, 8):
        out = opener(threads)._run(crops)
        for name, a, b in zip(one.output_names, ref, out, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"{backend} {name}: 1 vs {threads} threads")


_OLDER_ISA_RUN = """
import sys
import numpy as np
from pathlib import Path
from hdtf3d.encoders.backends import open_openvino
crops = np.random.default_rng(0).random((1, 3, 224, 224), dtype=np.float32)
out = open_openvino(Path(sys.argv[1]), "fp32", 1, set())._run(crops)
np.savez(sys.argv[2], *out)
"""


def test_openvino_older_isa_within_tolerance(tmp_path: Path) -> None:
    """OpenVINO's instruction set is capped by oneDNN's ``ONEDNN_MAX_CPU_ISA`` (SSE4.1 here: other
    kernels, ~5x slower): the f32 outputs differ in the last bits (measured max 1.9e-6 here) and stay
    within the cross-ISA tolerance, 1e-3 of each output's peak |value| (docs/determinism.md)."""
    if not FP32.is_file():
        pytest.skip(f"{FP32.name} not built: run .venv/bin/hdtf3d assets build-demo --encoders-only")
    crops = np.random.default_rng(0).random((1, 3, 224, 224), dtype=np.float32)
    native = open_openvino(FP32, "fp32", 1, set())._run(crops)
    env = {**os.environ, "ONEDNN_MAX_CPU_ISA": "SSE41"}
    res = subprocess.run([sys.executable, "-c", _OLDER_ISA_RUN, str(FP32), str(tmp_path / "older.npz")],
                         env=env, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    with np.load(tmp_path / "older.npz") as older:
        for i, a in enumerate(native):
            b = older[f"arr_{i}"]
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-3 * float(np.abs(a).max()))

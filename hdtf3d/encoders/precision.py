"""Which numeric precision (and runtime) the encoders use on this machine, and why.

Precisions and the runtime that executes each:

=========  ==========================================  =============================================
precision  runtime                                     needs
=========  ==========================================  =============================================
fp32       onnxruntime (CPU, or CUDA with --device)    nothing (today's reference path)
bf16       OpenVINO CPU, ``INFERENCE_PRECISION_HINT``  AMX-BF16 or AVX512-BF16 (``/proc/cpuinfo``),
                                                       ``pip install openvino``
int8       OpenVINO CPU on the static QDQ model        AVX2, VNNI or AMX-INT8, the int8 model built
           (onnxruntime when OpenVINO is absent)       by ``hdtf3d assets build-int8``
fp16       onnxruntime CUDA provider                   a GPU: ``pip install onnxruntime-gpu``
=========  ==========================================  =============================================

``auto`` tries, fastest first, fp16 on a GPU, else int8 then bf16 on the CPU (measured on this
project's 2-core Xeon with AMX: int8 ~8x, bf16 ~5x onnxruntime fp32; on a 2-core AMD EPYC with AVX2
only, int8 1.66x per image, the encode stage of a 100-frame track 1.92x) and takes the first one that is
usable here *and* whose measured parity with fp32 (hdtf3d.encoders.parity) is within tolerance;
otherwise fp32, with the reasons. Nothing is assumed: a precision whose parity is not within
tolerance is never chosen by ``auto`` (an explicit ``--precision`` is obeyed and its parity
recorded).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

PRECISIONS = ("auto", "fp32", "bf16", "int8", "fp16")
AUTO_ORDER_GPU = ("fp16",)
AUTO_ORDER_CPU = ("int8", "bf16")
BF16_FLAGS = ("amx_bf16", "avx512_bf16")
#: CPU flags with int8 kernels faster than fp32 (AVX2's 8-bit multiply-add is enough: measured above)
INT8_FLAGS = ("amx_int8", "avx512_vnni", "avx_vnni", "avx2")
OPENVINO_PIP = "pip install openvino"
CUDA_PIP = "pip install onnxruntime-gpu"


@lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """Instruction-set flags of this CPU from ``/proc/cpuinfo`` (empty where it cannot be read)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def openvino_available() -> bool:
    """True when the ``openvino`` package can be imported."""
    return importlib.util.find_spec("openvino") is not None


@dataclass(frozen=True)
class Machine:
    """What this machine offers the encoders (a value, so decisions are testable anywhere)."""

    flags: frozenset[str]  #: CPU flags (cpu_flags())
    ort_providers: tuple[str, ...]  #: onnxruntime.get_available_providers()
    openvino: bool  #: openvino importable

    @staticmethod
    def here() -> Machine:
        import onnxruntime as ort

        return Machine(cpu_flags(), tuple(ort.get_available_providers()), openvino_available())

    @property
    def has_cuda(self) -> bool:
        return "CUDAExecutionProvider" in self.ort_providers


def runtime_for(precision: str, machine: Machine) -> str:
    """The runtime that executes ``precision`` here: "onnxruntime" or "openvino"."""
    if precision == "bf16" or (precision == "int8" and machine.openvino):
        return "openvino"
    return "onnxruntime"


def unusable_reason(precision: str, machine: Machine, device: str, int8_problem: str | None) -> str | None:
    """None when ``precision`` can run here with ``device`` (auto/cpu/cuda), else why not (one line).

    int8_problem: why the int8 model is not usable (None: built and verified).
    """
    if precision == "fp32":
        return None
    if precision == "fp16":
        if device == "cpu":
            return "fp16 runs on a GPU only (--device cpu)"
        if not machine.has_cuda:
            return f"fp16 needs onnxruntime's CUDA provider (a GPU and `{CUDA_PIP}`)"
        return None
    if device == "cuda":
        return f"{precision} is a CPU precision; --device cuda runs fp32 or fp16"
    if precision == "bf16":
        if not machine.flags & set(BF16_FLAGS):
            return f"this CPU has no bf16 instructions ({' / '.join(BF16_FLAGS)} not in /proc/cpuinfo)"
        if not machine.openvino:
            return f"bf16 runs with OpenVINO, which is not installed: {OPENVINO_PIP}"
        return None
    if precision == "int8":
        return int8_problem
    raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")


def auto_candidates(machine: Machine, device: str) -> list[tuple[str, str]]:
    """(precision, why it is not tried) for auto's fast candidates, fastest first; '' = try it.

    int8 is only worth it with 8-bit SIMD multiply-add (AVX2, VNNI, AMX-INT8): on older CPUs it is not
    faster than fp32.
    """
    out: list[tuple[str, str]] = []
    if device != "cpu" and machine.has_cuda:
        out += [(p, "") for p in AUTO_ORDER_GPU]
        return out
    for p in AUTO_ORDER_CPU:
        if p == "int8" and not machine.flags & set(INT8_FLAGS):
            out.append((p, f"this CPU has no fast int8 instructions ({' / '.join(INT8_FLAGS)})"))
        else:
            out.append((p, ""))
    return out

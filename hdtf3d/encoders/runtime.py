"""Run the exported EMOCA-v2 encoders (real or demo), batched, in the precision this machine does best.

E_e's expression replaces E_c's (kept as ``expression_coarse``); E_e's jaw (and global pose) replace
E_c's when E_e predicts them, as in EMOCA's ``ExpDECA.decompose_code``.

Precision (``EncoderConfig.precision``, ``--precision``): see hdtf3d.encoders.precision for what runs
where and how ``auto`` decides; ``plan_precision`` resolves it (measuring parity the first time, see
hdtf3d.encoders.parity) and ``EmocaEncoders.plan`` says what was chosen and why.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d import threads
from hdtf3d.encoders import parity as parity_mod
from hdtf3d.encoders.backends import EncoderSession, open_onnxruntime, open_openvino
from hdtf3d.encoders.code_layout import COARSE_SPLITS, N_EXPRESSION
from hdtf3d.encoders.int8 import file_sha256, int8_path, int8_problem
from hdtf3d.encoders.precision import PRECISIONS, Machine, auto_candidates, runtime_for, unusable_reason
from hdtf3d.encoders.preprocess import to_model_input
from hdtf3d.errors import AssetError, HDTF3DError, MissingDependencyError
from hdtf3d.types import EncoderCrops, FlameCodes

#: accelerators tried first when present, CPU always last
PREFERRED_PROVIDERS = (
    "CUDAExecutionProvider",
    "ROCMExecutionProvider",
    "CoreMLExecutionProvider",
    "DmlExecutionProvider",
    "CPUExecutionProvider",
)


@dataclass(frozen=True)
class EncoderConfig:
    """Encoder stage settings."""

    batch_size: int = 32  #: crops per encoder call
    device: str = "auto"  #: auto: best available provider; cpu: CPU only; cuda: CUDA or an error
    providers: tuple[str, ...] | None = None  #: explicit onnxruntime providers for fp32 (overrides device)
    threads: int | None = None  #: intra-op threads per session; None: hdtf3d.threads.current().intra_op
    precision: str = "auto"  #: auto|fp32|bf16|int8|fp16 (hdtf3d.encoders.precision); hashed as resolved
    parity_tolerance: float = parity_mod.DEFAULT_TOLERANCE  #: auto: max rel RMS error vs fp32 per output


def choose_providers(config: EncoderConfig, available: list[str]) -> list[str]:
    """onnxruntime providers for ``config`` given the ``available`` ones (MissingDependencyError for cuda)."""
    if config.providers:
        return list(config.providers)
    if config.device == "cpu":
        return ["CPUExecutionProvider"]
    if config.device == "cuda":
        if "CUDAExecutionProvider" not in available:
            raise MissingDependencyError(
                None, "--device cuda needs onnxruntime's CUDA provider: pip install onnxruntime-gpu"
            )
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    if config.device != "auto":
        raise ValueError(f"device must be auto, cpu or cuda, not {config.device!r}")
    return [p for p in PREFERRED_PROVIDERS if p in available]


@dataclass(frozen=True)
class PrecisionPlan:
    """What the encoders run with: precision, runtime, why, and the measured parity (None for fp32)."""

    precision: str  #: fp32, bf16, int8 or fp16
    requested: str  #: what the config asked for (auto or one of the above)
    runtime: str  #: onnxruntime or openvino
    runtime_version: str
    reason: str  #: one line: why this precision (auto: why the faster ones were not taken)
    parity: dict[str, Any] | None = field(default=None, compare=False)  #: parity record (fp32: None)

    @property
    def label(self) -> str:
        """e.g. 'bf16 openvino 2026.5.0'."""
        return f"{self.precision} {self.runtime} {self.runtime_version}"

    def describe(self) -> dict[str, Any]:
        """The ``encoder_runtime`` metadata of a shard."""
        return {
            "precision": self.precision,
            "requested": self.requested,
            "runtime": self.runtime,
            "runtime_version": self.runtime_version,
            "reason": self.reason,
            "parity": self.parity,
        }


def _runtime_version(runtime: str) -> str:
    if runtime == "openvino":
        import openvino

        return str(openvino.__version__).split("-")[0]
    import onnxruntime

    return str(onnxruntime.__version__)


def _required(kind: str) -> set[str]:
    return {name for name, _ in COARSE_SPLITS} if kind == "coarse" else {"expression"}


def open_pair(
    precision: str, files: dict[str, Path], config: EncoderConfig, machine: Machine
) -> dict[str, EncoderSession]:
    """{"coarse": session, "expression": session} for ``precision`` (already known to be usable)."""
    n = config.threads or threads.current().intra_op
    out = {}
    for kind, path in files.items():
        req = _required(kind)
        if precision == "fp32":
            out[kind] = open_onnxruntime(path, choose_providers(config, list(machine.ort_providers)), n, req)
        elif precision == "fp16":
            out[kind] = open_onnxruntime(
                path, ["CUDAExecutionProvider", "CPUExecutionProvider"], n, req, True
            )
        elif precision == "bf16":
            out[kind] = open_openvino(path, "bf16", n, req)
        elif runtime_for("int8", machine) == "openvino":
            out[kind] = open_openvino(int8_path(path), "int8", n, req)
        else:
            out[kind] = open_onnxruntime(int8_path(path), ["CPUExecutionProvider"], n, req)
    return out


def _runner(sessions: dict[str, EncoderSession], batch: int) -> parity_mod.Runner:
    def run(images: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        out: dict[str, dict[str, list[np.ndarray]]] = {k: {} for k in sessions}
        for s in range(0, len(images), batch):
            for kind, sess in sessions.items():
                for name, value in sess.run(np.ascontiguousarray(images[s : s + batch])).items():
                    out[kind].setdefault(name, []).append(value)
        return {k: {n: np.concatenate(v) for n, v in d.items()} for k, d in out.items()}

    return run


def measure_parity(
    precision: str, files: dict[str, Path], config: EncoderConfig, machine: Machine
) -> dict[str, Any]:
    """Parity record of ``precision`` vs fp32 for ``files`` ({"coarse", "expression"}), cached."""
    runtime = runtime_for(precision, machine)
    label = f"{runtime} {_runtime_version(runtime)}"
    shas = {k: file_sha256(p) for k, p in files.items()}
    if precision == "int8":
        shas |= {f"{k}.int8": file_sha256(int8_path(p)) for k, p in files.items()}
    key = parity_mod.parity_key(shas, precision, label)

    def make() -> dict[str, Any]:
        cpu = EncoderConfig(
            batch_size=config.batch_size, device="cpu", threads=config.threads, precision="fp32"
        )
        reference = _runner(open_pair("fp32", files, cpu, machine), config.batch_size)
        fast = _runner(open_pair(precision, files, config, machine), config.batch_size)
        measured = parity_mod.measure(reference, fast)
        return {
            "precision": precision,
            "runtime": label,
            "reference": f"onnxruntime {_runtime_version('onnxruntime')} fp32 CPU",
            "files_sha256": shas,
            **measured,
        }

    return parity_mod.cached(key, make, config.parity_tolerance)


def plan_precision(
    config: EncoderConfig, coarse: Path, expression: Path, machine: Machine | None = None
) -> PrecisionPlan:
    """Resolve ``config.precision`` for these encoder files on ``machine`` (default: this one)."""
    for path in (coarse, expression):
        if not Path(path).is_file():
            raise AssetError(path, "encoder ONNX file is missing; fix: hdtf3d assets check")
    st = tuple((str(Path(p).resolve()), Path(p).stat().st_mtime_ns) for p in (coarse, expression))
    return _plan(config, st, machine or Machine.here())


@lru_cache(maxsize=8)
def _plan(config: EncoderConfig, files_stat: tuple[tuple[str, int], ...], machine: Machine) -> PrecisionPlan:
    files = {"coarse": Path(files_stat[0][0]), "expression": Path(files_stat[1][0])}
    requested = config.precision
    if requested not in PRECISIONS:
        raise HDTF3DError(None, f"precision must be one of {', '.join(PRECISIONS)}, not {requested!r}")

    def int8_issue() -> str | None:
        return next((p for p in (int8_problem(f) for f in files.values()) if p), None)

    def plan(precision: str, reason: str, parity: dict[str, Any] | None) -> PrecisionPlan:
        runtime = runtime_for(precision, machine)
        return PrecisionPlan(precision, requested, runtime, _runtime_version(runtime), reason, parity)

    if requested != "auto":
        why = unusable_reason(
            requested, machine, config.device, int8_issue() if requested == "int8" else None
        )
        if why is not None:
            cls = MissingDependencyError if "pip install" in why else HDTF3DError
            raise cls(None, f"--precision {requested}: {why}; use --precision auto or fp32")
        parity = None if requested == "fp32" else measure_parity(requested, files, config, machine)
        return plan(requested, f"requested {requested}", parity)
    rejected = []
    for precision, skip in auto_candidates(machine, config.device):
        why = skip or unusable_reason(
            precision, machine, config.device, int8_issue() if precision == "int8" else None
        )
        if why:
            rejected.append(f"{precision}: {why}")
            continue
        parity = measure_parity(precision, files, config, machine)
        if parity["within_tolerance"]:
            note = f"; not {'; '.join(rejected)}" if rejected else ""
            return plan(precision, f"auto: {parity_mod.line(parity)}{note}", parity)
        rejected.append(
            f"{precision}: worst rel RMS {parity['worst_rel_rms']:.3g} ({parity['worst_output']}) "
            f"> tolerance {config.parity_tolerance:g}"
        )
    return plan("fp32", "auto: fp32 (" + ("; ".join(rejected) or "no faster precision here") + ")", None)


def parity_report(coarse: Path, expression: Path) -> list[str]:
    """One line per fast precision (its parity, measured now or cached, or why it cannot run here) and
    what ``auto`` picks (``hdtf3d assets parity``)."""
    files = {"coarse": Path(coarse), "expression": Path(expression)}
    machine, config = Machine.here(), EncoderConfig()
    issue = next((p for p in map(int8_problem, files.values()) if p), None)
    lines = []
    for precision in ("int8", "bf16", "fp16"):
        why = unusable_reason(precision, machine, config.device, issue if precision == "int8" else None)
        record = None if why else measure_parity(precision, files, config, machine)
        lines.append(parity_mod.line(record) if record else f"{precision}: not usable here: {why}")
    plan = plan_precision(config, coarse, expression, machine)
    return lines + [f"--precision auto -> {plan.label} ({plan.reason})"]


class EmocaEncoders:
    """EMOCA-v2 E_c + E_e as two sessions in the planned precision; ``run(crops) -> FlameCodes``.

    ``plan``: the precision plan the caller already resolved (``plan_precision``), so that the shard's
    config hash, its metadata and the sessions use one decision; None: resolved here.
    """

    def __init__(
        self,
        coarse: Path,
        expression: Path,
        config: EncoderConfig | None = None,
        plan: PrecisionPlan | None = None,
    ) -> None:
        self.config = config or EncoderConfig()
        machine = Machine.here()
        self.plan = plan or plan_precision(self.config, coarse, expression, machine)
        pair = open_pair(
            self.plan.precision, {"coarse": coarse, "expression": expression}, self.config, machine
        )
        self._coarse, self._expression = pair["coarse"], pair["expression"]
        # demo flag from the fp32 files' metadata (the int8 QDQ copy keeps it too)
        meta = [s.metadata for s in (self._coarse, self._expression)]
        self.is_demo = any(m.get("hdtf3d.demo") == "true" for m in meta)  #: demo weights: not meaningful

    @property
    def output_sizes(self) -> dict[str, int]:
        """FlameCodes field -> width K of its (B, K) array."""
        return dict(COARSE_SPLITS) | {"expression_coarse": N_EXPRESSION}

    @property
    def providers(self) -> list[str]:
        """Execution providers in use (coarse session; both are opened alike)."""
        return list(self._coarse.providers)

    def _run(self, images: np.ndarray) -> dict[str, np.ndarray]:
        """images: (B, 3, 224, 224) -> named (B, K) outputs, E_e overriding E_c."""
        coarse = self._coarse.run(images)
        out = {**coarse, **self._expression.run(images)}
        out["expression_coarse"] = coarse["expression"]
        return out

    def run(self, crops: EncoderCrops) -> FlameCodes:
        """crops.images (B, 224, 224, 3) float32 in [0, 1] -> FlameCodes (B, K) float32.

        Rows where ``crops.valid`` is False are not run and come back NaN.
        """
        images = to_model_input(crops.images)
        valid = np.flatnonzero(np.asarray(crops.valid, bool))
        out = {n: np.full((len(images), k), np.nan, np.float32) for n, k in self.output_sizes.items()}
        step = max(1, self.config.batch_size)
        for start in range(0, len(valid), step):
            rows = valid[start : start + step]
            for name, value in self._run(np.ascontiguousarray(images[rows])).items():
                out[name][rows] = value
        return FlameCodes(
            shape=out["shape"],
            expression=out["expression"],
            expression_coarse=out["expression_coarse"],
            pose_global=out["pose_global"],
            pose_jaw=out["pose_jaw"],
            albedo=out["albedo"],
            light_sh=out["light_sh"],
            cam_weak=out["cam_weak"],
        )

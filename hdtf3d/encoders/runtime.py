"""Run the exported EMOCA-v2 encoders (real or demo) with onnxruntime, batched.

E_e's expression replaces E_c's (kept as ``expression_coarse``); E_e's jaw (and global pose) replace
E_c's when E_e predicts them, as in EMOCA's ``ExpDECA.decompose_code``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hdtf3d import threads
from hdtf3d.encoders.emoca import COARSE_SPLITS, N_EXPRESSION
from hdtf3d.encoders.preprocess import INPUT_NAME, to_model_input
from hdtf3d.errors import AssetError, MissingDependencyError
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

    batch_size: int = 32  #: crops per onnxruntime call
    device: str = "auto"  #: auto: best available provider; cpu: CPU only; cuda: CUDA or an error
    providers: tuple[str, ...] | None = None  #: explicit onnxruntime providers (overrides device)
    threads: int | None = None  #: intra-op threads per session; None: hdtf3d.threads.current().intra_op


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


def _open(path: Path, config: EncoderConfig, required: set[str]):  # type: ignore[no-untyped-def]
    import onnxruntime as ort

    if not Path(path).is_file():
        raise AssetError(path, "encoder ONNX file is missing; fix: hdtf3d assets check")
    options = ort.SessionOptions()
    options.intra_op_num_threads = config.threads or threads.current().intra_op
    options.inter_op_num_threads = 1
    providers = choose_providers(config, ort.get_available_providers())
    try:
        session = ort.InferenceSession(str(path), sess_options=options, providers=providers)
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises several unrelated types
        raise AssetError(path, f"not a loadable ONNX encoder ({type(exc).__name__}: {exc})") from exc
    names = {o.name for o in session.get_outputs()}
    inputs = [i.name for i in session.get_inputs()]
    if inputs != [INPUT_NAME] or not required <= names:
        raise AssetError(path, f"unexpected encoder signature: inputs {inputs}, outputs {sorted(names)}")
    return session


class EmocaEncoders:
    """EMOCA-v2 E_c + E_e as two onnxruntime sessions; ``run(crops) -> FlameCodes``."""

    def __init__(self, coarse: Path, expression: Path, config: EncoderConfig | None = None) -> None:
        self.config = config or EncoderConfig()
        self._coarse = _open(coarse, self.config, {name for name, _ in COARSE_SPLITS})
        self._expression = _open(expression, self.config, {"expression"})
        self._coarse_names = [o.name for o in self._coarse.get_outputs()]
        self._expression_names = [o.name for o in self._expression.get_outputs()]
        meta = [s.get_modelmeta().custom_metadata_map for s in (self._coarse, self._expression)]
        self.is_demo = any(m.get("hdtf3d.demo") == "true" for m in meta)  #: demo weights: not meaningful

    @property
    def output_sizes(self) -> dict[str, int]:
        """FlameCodes field -> width K of its (B, K) array."""
        return dict(COARSE_SPLITS) | {"expression_coarse": N_EXPRESSION}

    @property
    def providers(self) -> list[str]:
        """Execution providers in use (coarse session; both are opened alike)."""
        return list(self._coarse.get_providers())

    def _run(self, images: np.ndarray) -> dict[str, np.ndarray]:
        """images: (B, 3, 224, 224) -> named (B, K) outputs, E_e overriding E_c."""
        coarse = dict(zip(self._coarse_names, self._coarse.run(None, {INPUT_NAME: images}), strict=True))
        expression = dict(
            zip(self._expression_names, self._expression.run(None, {INPUT_NAME: images}), strict=True)
        )
        out = {**coarse, **expression}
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

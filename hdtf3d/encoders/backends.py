"""One encoder ONNX file opened in one runtime: ``session.run(images) -> {output name: (B, K)}``.

``open_onnxruntime`` (fp32 on CPU/CUDA, int8 QDQ on CPU, fp16 on CUDA) and ``open_openvino`` (bf16
via ``INFERENCE_PRECISION_HINT``, int8 QDQ; telemetry switched off) return the same ``EncoderSession``.
Every session runs single-stream with a fixed thread count and no CPU pinning, so results are the
same bit for bit on one machine whatever the batch composition (checked in tests).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.encoders.precision import CUDA_PIP, OPENVINO_PIP
from hdtf3d.encoders.preprocess import INPUT_NAME
from hdtf3d.errors import AssetError, MissingDependencyError

# OpenVINO's telemetry forks a process to send usage data when a model is read; never from here (the
# fork also copies this process's threads' state: it hung the child in FFmpeg's slice-thread cleanup)
os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")


@dataclass
class EncoderSession:
    """A loaded encoder: output names in order, runtime label and the ONNX metadata map."""

    output_names: list[str]
    runtime: str  #: "onnxruntime" or "openvino"
    runtime_version: str
    providers: list[str]  #: onnxruntime providers in use ([] for OpenVINO: ["openvino:CPU"])
    metadata: dict[str, str]
    _run: Any = field(repr=False)

    def run(self, images: np.ndarray) -> dict[str, np.ndarray]:
        """images (B, 3, 224, 224) float32 -> {name: (B, K) float32}."""
        return dict(zip(self.output_names, self._run(images), strict=True))


def _check_signature(path: Path, inputs: list[str], outputs: list[str], required: set[str]) -> None:
    if inputs != [INPUT_NAME] or not required <= set(outputs):
        raise AssetError(path, f"unexpected encoder signature: inputs {inputs}, outputs {sorted(outputs)}")


def _fp16_model_bytes(path: Path) -> bytes:
    """The fp32 ONNX at ``path`` converted to fp16 weights/activations, float32 input and outputs."""
    import onnx
    from onnxruntime.transformers.float16 import convert_float_to_float16

    model = convert_float_to_float16(onnx.load(str(path)), keep_io_types=True)
    return bytes(model.SerializeToString())


def _cached_session(ort: Any, path: Path, options: Any, providers: list[str]) -> Any:
    """A session of ``path`` through onnxruntime's optimised-model cache (:mod:`hdtf3d.encoders.ort_cache`):
    the cached optimised graph loaded with optimisation off, else optimised now and saved for next time
    (the same outputs bit for bit); without a usable cache folder, or when the optimised graph cannot be
    written there, a plain session (a model that does not load fails there, with its own error)."""
    from hdtf3d.assets.registry import cache_root
    from hdtf3d.encoders import ort_cache
    from hdtf3d.encoders.int8 import file_sha256

    folder = ort_cache.private_dir(cache_root())
    if folder is None:
        return ort.InferenceSession(str(path), sess_options=options(), providers=providers)
    key = ort_cache.cache_key(file_sha256(path), ort.__version__, "as stored", providers)
    final = folder / f"{key}.onnx"
    if ort_cache.usable_file(final):
        opts = options()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        try:
            return ort.InferenceSession(str(final), sess_options=opts, providers=providers)
        except Exception:  # noqa: BLE001 - a damaged cached file: removed, remade below
            final.unlink(missing_ok=True)
    temp = ort_cache.temp_path(folder, key)
    opts = options()
    opts.optimized_model_filepath = str(temp)
    opts.log_severity_level = 3  # not its warning that the saved graph is for this machine (the key says so)
    try:
        session = ort.InferenceSession(str(path), sess_options=opts, providers=providers)
    except Exception:  # noqa: BLE001 - e.g. the optimised graph cannot be written (full disk): no cache
        temp.unlink(missing_ok=True)
        return ort.InferenceSession(str(path), sess_options=options(), providers=providers)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    ort_cache.publish(temp, final)
    return session


def open_onnxruntime(
    path: Path, providers: list[str], threads: int, required: set[str], fp16: bool = False
) -> EncoderSession:
    """onnxruntime session of ``path`` (fp16: converted in memory, for the CUDA provider)."""
    import onnxruntime as ort

    if not Path(path).is_file():
        raise AssetError(path, "encoder ONNX file is missing; fix: hdtf3d assets check")
    if fp16 and "CUDAExecutionProvider" not in ort.get_available_providers():
        raise MissingDependencyError(None, f"--precision fp16 needs onnxruntime's CUDA provider: {CUDA_PIP}")

    def options() -> Any:
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        return opts

    try:
        if fp16:
            model = _fp16_model_bytes(path)
            session = ort.InferenceSession(model, sess_options=options(), providers=providers)
        else:
            session = _cached_session(ort, Path(path), options, providers)
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises several unrelated types
        raise AssetError(path, f"not a loadable ONNX encoder ({type(exc).__name__}: {exc})") from exc
    outputs = [o.name for o in session.get_outputs()]
    _check_signature(path, [i.name for i in session.get_inputs()], outputs, required)
    return EncoderSession(
        output_names=outputs,
        runtime="onnxruntime",
        runtime_version=ort.__version__,
        providers=list(session.get_providers()),
        metadata=dict(session.get_modelmeta().custom_metadata_map),
        _run=lambda images: session.run(None, {INPUT_NAME: images}),
    )


def _onnx_metadata(path: Path) -> dict[str, str]:
    from hdtf3d.encoders.onnx_metadata import read_metadata_props

    try:
        return read_metadata_props(path)
    except (OSError, ValueError) as exc:
        raise AssetError(path, f"not a readable ONNX file ({exc})") from exc


def _compiled_openvino(ov: Any, path: Path, precision: str, config: dict[str, Any]) -> Any:
    """``path`` compiled for OpenVINO's CPU plugin through the compiled-model cache: the blob a first
    compile exported (``<user cache dir>/openvino/<key>.blob``, the key as onnxruntime's cache makes it,
    :mod:`hdtf3d.encoders.ort_cache`, with the CPU properties in it) imported, else compiled now and
    exported for next time (the same outputs bit for bit, tested); without a usable cache folder, or
    when the blob cannot be written, a plain compile. A blob that does not import is removed and remade."""
    import io
    import json

    from hdtf3d.assets.registry import cache_root
    from hdtf3d.encoders import ort_cache
    from hdtf3d.encoders.int8 import file_sha256

    core = ov.Core()
    folder = ort_cache.private_dir(cache_root(), "openvino")
    if folder is None:
        return core.compile_model(core.read_model(str(path)), "CPU", config)
    device = ["openvino:CPU", json.dumps(config, sort_keys=True)]
    key = ort_cache.cache_key(file_sha256(path), ov.__version__, precision, device)
    final = folder / f"{key}.blob"
    cached = ort_cache.read_private(final)
    if cached is not None:
        try:
            return core.import_model(cached, "CPU", config)
        except Exception:  # noqa: BLE001 - a damaged blob: removed, remade below
            final.unlink(missing_ok=True)
    compiled = core.compile_model(core.read_model(str(path)), "CPU", config)
    temp = ort_cache.temp_path(folder, key)
    try:
        blob = io.BytesIO()
        compiled.export_model(blob)
        with open(temp, "xb") as fh:
            fh.write(blob.getbuffer())
    except Exception:  # noqa: BLE001 - e.g. a full disk: this compile is used, nothing is cached
        temp.unlink(missing_ok=True)
        return compiled
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    ort_cache.publish(temp, final)
    return compiled


def openvino_config(precision: str, threads: int) -> dict[str, Any]:
    """OpenVINO CPU properties: one stream, fixed threads, no pinning; bf16 or f32 inference."""
    return {
        "INFERENCE_PRECISION_HINT": "bf16" if precision == "bf16" else "f32",
        "INFERENCE_NUM_THREADS": int(threads),
        "NUM_STREAMS": 1,
        "PERFORMANCE_HINT": "LATENCY",
        "ENABLE_CPU_PINNING": False,
        "ENABLE_HYPER_THREADING": False,
    }


def open_openvino(path: Path, precision: str, threads: int, required: set[str]) -> EncoderSession:
    """OpenVINO CPU session of ``path`` (bf16 or the int8 QDQ model)."""
    try:
        import openvino as ov
    except ImportError as exc:
        raise MissingDependencyError(
            None, f"--precision {precision} runs with OpenVINO: {OPENVINO_PIP}"
        ) from exc
    if not Path(path).is_file():
        raise AssetError(path, "encoder ONNX file is missing; fix: hdtf3d assets check")
    try:
        compiled = _compiled_openvino(ov, Path(path), precision, openvino_config(precision, threads))
    except Exception as exc:  # noqa: BLE001 - OpenVINO raises RuntimeError subclasses of many kinds
        raise AssetError(path, f"OpenVINO cannot load this encoder ({type(exc).__name__}: {exc})") from exc
    outputs = [o.get_any_name() for o in compiled.outputs]
    _check_signature(path, [i.get_any_name() for i in compiled.inputs], outputs, required)
    request = compiled.create_infer_request()
    ports = list(compiled.outputs)

    def run(images: np.ndarray) -> list[np.ndarray]:
        result = request.infer({0: images})
        return [np.array(result[p], dtype=np.float32, copy=True) for p in ports]

    return EncoderSession(
        output_names=outputs,
        runtime="openvino",
        runtime_version=ov.__version__.split("-")[0],
        providers=["openvino:CPU"],
        metadata=_onnx_metadata(path),
        _run=run,
    )

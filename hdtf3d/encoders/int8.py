"""Static int8 (QDQ) versions of the encoder ONNX files, calibrated on real face crops.

``build_int8(fp32)`` writes, next to ``<name>.onnx``:

- ``<name>.int8.onnx``: onnxruntime ``quantize_static`` output, QDQ format, per-channel int8 weights,
  uint8 activations calibrated (MinMax) on ``realcrops.calibration_crops()`` (64 real crops from the
  bundled demo clip, even frames). Mixed precision: the ResNet backbone is quantised, two parts stay
  fp32 (:func:`fp32_nodes`):

  - the regressor head after the last convolution (pooling, the two Linear layers, the split into
    codes; <1 % of the FLOPs), because one uint8 scale over all 236 coarse outputs (cam scale ~3 next
    to poses ~0.01) rounds the small codes to zero;
  - the stem, the first convolution (7x7 on the image), the layer whose rounding every later one
    carries. Measured with OpenVINO on the AVX2 machine (parity crops, demo weights): the coarse
    encoder's worst rel_rms 0.214 -> 0.142 (tolerance 0.15), at 28 instead of 24 ms/img (fp32: 47);
    the expression encoder's is 0.080 either way;
- ``<name>.int8.json``: ``{"format": "hdtf3d-int8/2", "sha256": <int8 file>, "source_sha256": <fp32
  file>, "calibration": {clip, clip_sha256, frames, method}, "onnxruntime": <version>}``.

The same fp32 file, clip and onnxruntime version give the same int8 file (checked by sha256 in
tests). ``int8_problem(fp32)`` says why an int8 model is not usable (missing, stale, corrupt), with
the command that fixes it. Run by ``hdtf3d assets build-int8`` (and ``make setup``).
"""

from __future__ import annotations

import json
import os
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.checksums import sha256_file
from hdtf3d.encoders.preprocess import INPUT_NAME, to_model_input
from hdtf3d.encoders.realcrops import DEMO_CLIP, calibration_crops, describe_clip
from hdtf3d.errors import AssetError

FORMAT = "hdtf3d-int8/2"  #: /2: fp32 stem + head (/1: fp32 head only; rebuilt by ``FIX``)
FIX = "hdtf3d assets build-int8"


def int8_path(fp32: Path) -> Path:
    """``<dir>/<name>.int8.onnx`` for ``<dir>/<name>.onnx``."""
    return Path(fp32).with_suffix(".int8.onnx")


def sidecar_path(fp32: Path) -> Path:
    """``<dir>/<name>.int8.json``: checksums and calibration of the int8 model."""
    return Path(fp32).with_suffix(".int8.json")


@lru_cache(maxsize=16)
def _sha256(path: Path, size: int, mtime_ns: int) -> str:
    from hdtf3d.assets.registry import _VerifyCache  # the assets' (size, mtime) -> sha256 memo file

    return _VerifyCache().sha256(path)


def file_sha256(path: Path) -> str:
    """sha256 of ``path``, memoised by (path, size, mtime) in-process and in the assets' verify cache."""
    st = Path(path).stat()
    return _sha256(Path(path).resolve(), st.st_size, st.st_mtime_ns)


def read_sidecar(fp32: Path) -> dict[str, Any] | None:
    """The int8 record of ``fp32`` (None when absent or unreadable)."""
    try:
        data = json.loads(sidecar_path(fp32).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) and str(data.get("format", "")).startswith("hdtf3d-int8/") else None


def int8_problem(fp32: Path) -> str | None:
    """None when ``<name>.int8.onnx`` exists, was built from this fp32 file and matches its sha256."""
    record, model = read_sidecar(fp32), int8_path(fp32)
    if record is None or not model.is_file():
        return f"{model}: int8 model not built; fix: {FIX}"
    if record.get("format") != FORMAT:
        return f"{model}: built by another hdtf3d version ({record.get('format')}, not {FORMAT}); fix: {FIX}"
    if record.get("source_sha256") != file_sha256(fp32):
        return f"{model}: built from another version of {Path(fp32).name}; fix: {FIX}"
    if record.get("sha256") != file_sha256(model):
        return f"{model}: corrupt (sha256 does not match {sidecar_path(fp32).name}); fix: {FIX}"
    return None


class _Reader:
    """onnxruntime CalibrationDataReader over a fixed array of crops, 8 at a time."""

    def __init__(self, images: np.ndarray) -> None:
        self.images, self.pos = images, 0

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self.pos >= len(self.images):
            return None
        batch = self.images[self.pos : self.pos + 8]
        self.pos += 8
        return {INPUT_NAME: batch}

    def rewind(self) -> None:
        self.pos = 0


def fp32_nodes(fp32: Path) -> list[str]:
    """Names of the graph nodes kept in fp32 (module doc): the first Conv (the stem) and every node
    after the last Conv (the regressor head)."""
    import onnx

    nodes = onnx.load(str(fp32), load_external_data=False).graph.node
    convs = [i for i, n in enumerate(nodes) if n.op_type == "Conv"]
    if not convs:
        raise AssetError(fp32, "no Conv node: not an EMOCA ResNet encoder, nothing to quantise")
    kept = [nodes[convs[0]], *nodes[convs[-1] + 1 :]]
    if any(not n.name for n in kept):  # quantize_static excludes nodes by name: an unnamed one would be int8
        raise AssetError(fp32, "the stem Conv or a head node has no name, so it cannot be kept in fp32: "
                               "export the encoder with node names (torch.onnx.export names them)")
    return [n.name for n in kept]


def build_int8(fp32: Path, clip: Path = DEMO_CLIP) -> Path:
    """Quantise ``fp32`` statically (QDQ) on real crops of ``clip``; returns the int8 file's path."""
    from onnxruntime import __version__ as ort_version
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    fp32 = Path(fp32)
    if not fp32.is_file():
        raise AssetError(fp32, "encoder ONNX file is missing; fix: hdtf3d assets check")
    frames, crops = calibration_crops(clip)
    images = to_model_input(crops)
    out = int8_path(fp32)
    with tempfile.TemporaryDirectory(prefix="hdtf3d-int8-", dir=out.parent) as tmp:
        staged = Path(tmp) / out.name
        quantize_static(
            str(fp32),
            str(staged),
            _Reader(images),  # type: ignore[arg-type]
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax,
            nodes_to_exclude=fp32_nodes(fp32),
        )
        os.replace(staged, out)
    record = {
        "format": FORMAT,
        "file": out.name,
        "sha256": sha256_file(out),
        "source": fp32.name,
        "source_sha256": sha256_file(fp32),
        "calibration": {
            **describe_clip(clip, frames),
            "method": "MinMax, QDQ, per-channel s8 weights, u8 activations, fp32 stem and head "
            "(onnxruntime.quantization.quantize_static)",
        },
        "onnxruntime": ort_version,
    }
    side = sidecar_path(fp32)
    tmp_side = side.with_name(side.name + ".tmp")
    tmp_side.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    os.replace(tmp_side, side)
    return out

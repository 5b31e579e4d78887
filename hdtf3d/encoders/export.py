"""Export EMOCA encoders (real checkpoint or demo weights) to ONNX, check parity, record checksums.

Both ONNX files take ``image``: ``(B, 3, 224, 224)`` float32 RGB in [0, 1] (dynamic ``B``; see
:mod:`hdtf3d.encoders.preprocess`) and return named ``(B, K)`` float32 outputs:

* coarse (E_c): ``shape`` 100, ``albedo`` 50, ``expression`` 50, ``pose_global`` 3, ``pose_jaw`` 3,
  ``cam_weak`` 3, ``light_sh`` 27
* expression (E_e): ``expression`` 50, plus ``pose_global`` and/or ``pose_jaw`` when the checkpoint has them

Parity: onnxruntime (CPU) vs torch on a seeded random batch; max abs diff must be <= ``PARITY_TOL``.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hdtf3d.assets.registry import sha256_file, write_manifest
from hdtf3d.encoders.checkpoint import load_emoca
from hdtf3d.encoders.code_layout import ExpressionPose
from hdtf3d.encoders.emoca import EmocaModules, NamedOutputs
from hdtf3d.encoders.preprocess import CROP_SIZE, INPUT_NAME
from hdtf3d.errors import AssetError, require

OPSET = 17
PARITY_TOL = 1e-4
PARITY_BATCH = 2
EMOCA_LICENCE = "EMOCA licence: non-commercial scientific research only (https://emoca.is.tue.mpg.de/license.html)"
INPUT_DOC = "image: (B, 3, 224, 224) float32 RGB in [0, 1], no mean/std normalisation"


def export_onnx(module: NamedOutputs, path: Path, metadata: dict[str, str]) -> Path:
    """Write ``module`` as ONNX (opset 17, dynamic batch, named outputs) with ``metadata`` props."""
    onnx = require("onnx", extra="export")
    path.parent.mkdir(parents=True, exist_ok=True)
    example = torch.zeros(1, 3, CROP_SIZE, CROP_SIZE)
    dynamic = {name: {0: "batch"} for name in [INPUT_NAME, *module.names]}
    tmp = path.with_name(path.name + ".tmp")
    with torch.no_grad(), warnings.catch_warnings():
        # the TorchScript exporter announces its own deprecation on every call; nothing to act on here
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            module.eval(),
            (example,),
            str(tmp),
            dynamo=False,  # TorchScript exporter: no onnxscript dependency, deterministic graphs
            opset_version=OPSET,
            input_names=[INPUT_NAME],
            output_names=module.names,
            dynamic_axes=dynamic,
        )
    model = onnx.load(str(tmp))
    for key, value in sorted({**metadata, "hdtf3d.input": INPUT_DOC}.items()):
        prop = model.metadata_props.add()
        prop.key, prop.value = key, value
    onnx.save(model, str(tmp))
    tmp.replace(path)
    return path


def parity(module: NamedOutputs, path: Path, seed: int = 0) -> float:
    """Max abs difference between onnxruntime and torch over all outputs on a seeded random batch."""
    import onnxruntime as ort

    generator = torch.Generator().manual_seed(seed)
    batch = torch.rand(PARITY_BATCH, 3, CROP_SIZE, CROP_SIZE, generator=generator)
    with torch.no_grad():
        expected = [t.numpy() for t in module.eval()(batch)]
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(module.names, {INPUT_NAME: batch.numpy()})
    return float(max(np.max(np.abs(np.asarray(g) - e)) for g, e in zip(got, expected, strict=True)))


def export_pair(
    modules: EmocaModules,
    out_dir: Path,
    names: tuple[str, str],
    entry: dict[str, Any],
    metadata: dict[str, str],
) -> dict[str, dict[str, Any]]:
    """Export E_c and E_e to ``out_dir/names[i]``, check parity, return their manifest entries.

    entry: fields shared by both manifest entries (demo, licence, description, fix).
    Raises AssetError when parity exceeds PARITY_TOL.
    """
    coarse, expression = modules.named()
    entries: dict[str, dict[str, Any]] = {}
    for asset_id, module, name in (
        ("encoder_coarse", coarse, names[0]),
        ("encoder_expression", expression, names[1]),
    ):
        meta = {**metadata, "hdtf3d.asset": asset_id, "hdtf3d.expression_pose": modules.expression_pose}
        path = export_onnx(module, out_dir / name, meta)
        diff = parity(module, path)
        print(f"{asset_id}: onnxruntime vs torch max abs diff {diff:.3g} (tolerance {PARITY_TOL:g})")
        if not diff <= PARITY_TOL:
            raise AssetError(path, f"ONNX parity {diff:.3g} > {PARITY_TOL:g}; the export is not trustworthy")
        entries[asset_id] = {
            **entry,
            "file": name,
            "sha256": sha256_file(path),
            "outputs": module.names,
            "parity_max_abs_diff": diff,
        }
    return entries


def export_emoca(
    checkpoint: Path, out_dir: Path, expression_pose: ExpressionPose | None = None
) -> dict[str, Any]:
    """EMOCA-v2 checkpoint -> ``emoca_coarse.onnx`` + ``emoca_expression.onnx`` + ``manifest.json``.

    Returns the manifest entries written (asset id -> file, sha256, parity, ...).
    """
    modules = load_emoca(Path(checkpoint), expression_pose)
    out_dir = Path(out_dir)
    source = {"source_checkpoint": Path(checkpoint).name, "source_sha256": sha256_file(Path(checkpoint))}
    entries = export_pair(
        modules,
        out_dir,
        ("emoca_coarse.onnx", "emoca_expression.onnx"),
        {
            "demo": False,
            "licence": EMOCA_LICENCE,
            "description": "EMOCA-v2 encoder exported from the user's checkpoint",
            "fix": f"hdtf3d assets export-emoca {checkpoint} -o {out_dir}",
            **source,
        },
        {"hdtf3d.demo": "false", "hdtf3d.source": source["source_checkpoint"]},
    )
    write_manifest(out_dir, entries)
    return entries

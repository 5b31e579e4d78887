"""Demo EMOCA-v2 encoders: the real architecture with fixed-seed weights. DEMO WEIGHTS — NOT MEANINGFUL.

They exist so the pipeline runs end to end without EMOCA's registration-only checkpoint; their outputs
do not depend on the face in any meaningful way. Construction (deterministic for a seed):

1. He-normal init from ``torch.manual_seed(seed)`` (DECA's init).
2. BatchNorm statistics set from one pass over :func:`~hdtf3d.encoders.preprocess.calibration_batch`
   (so activations stay O(1)), rounded to 2 significant digits so float noise between machines does
   not change the weights.
3. The last Linear layer replaced by seeded mixtures of the main directions in which the calibration
   images' features differ (see ``_calibrate_head``), scaled and offset per output so that on the
   calibration batch every output has a plausible mean and spread (``TARGETS``): |expression| mostly
   < 0.5, jaw opening ~0.03 +- 0.01 rad, camera scale ~9 (DECA's typical weak-perspective scale for
   a 224 crop) with tx, ty ~0.

The files are ~100 MB each, so they are built by ``make setup`` (``hdtf3d assets build-demo
--encoders-only``) rather than committed; their sha256s go to the generated ``encoders/manifest.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from hdtf3d.assets.registry import write_manifest
from hdtf3d.encoders.code_layout import COARSE_SPLITS, expression_splits
from hdtf3d.encoders.emoca import ResnetRegressor, build_emoca
from hdtf3d.encoders.export import export_pair
from hdtf3d.encoders.preprocess import calibration_batch, to_model_input

DEMO_NOTE = "DEMO WEIGHTS — NOT MEANINGFUL"
N_COMPONENTS = 4  #: principal feature directions the demo heads read from
DEMO_FILES = ("demo_emoca_coarse.onnx", "demo_emoca_expression.onnx")
#: output name -> (mean, std) per component on the calibration batch (scalars broadcast)
TARGETS: dict[str, tuple[list[float], list[float]]] = {
    "shape": ([0.0], [0.3]),
    "albedo": ([0.0], [0.3]),
    "expression": ([0.0], [0.15]),
    "pose_global": ([0.0], [0.03]),
    "pose_jaw": ([0.03, 0.0, 0.0], [0.01, 0.002, 0.002]),
    "cam_weak": ([9.0, 0.0, 0.0], [0.2, 0.01, 0.01]),
    "light_sh": ([1.0, 1.0, 1.0] + [0.0] * 24, [0.05]),
}


def _round_sig(x: torch.Tensor, digits: int = 2) -> torch.Tensor:
    """Round to ``digits`` significant digits (zeros stay zero)."""
    mag = torch.where(x == 0, torch.ones_like(x), 10 ** torch.floor(torch.log10(x.abs())))
    scale = 10.0 ** (digits - 1)
    return torch.round(x / mag * scale) * mag / scale


def calibrate_batchnorm(module: ResnetRegressor, images: torch.Tensor) -> None:
    """Set every BatchNorm's running stats from one train-mode pass over ``images`` (B,3,224,224)."""
    norms = [m for m in module.modules() if isinstance(m, nn.BatchNorm2d)]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None  # cumulative average: one batch -> its exact statistics
    module.train()
    with torch.no_grad():
        module.encoder(images)
    module.eval()
    for norm in norms:
        assert norm.running_mean is not None and norm.running_var is not None
        norm.running_mean.copy_(_round_sig(norm.running_mean))
        norm.running_var.copy_(_round_sig(norm.running_var).clamp_min(1e-4))
        norm.momentum = 0.1


def _calibrate_head(
    module: ResnetRegressor, images: torch.Tensor, splits: tuple[tuple[str, int], ...], seed: int
) -> None:
    """Re-derive the last Linear from the calibration features so outputs hit TARGETS.

    A random ResNet maps all images to nearly the same feature vector; reading outputs from random
    directions would amplify float32 noise. The head therefore reads seeded random mixtures of the
    top ``N_COMPONENTS`` principal directions of the hidden features (where images differ most).
    """
    mean_target = torch.cat([torch.tensor(TARGETS[n][0]).expand(size) for n, size in splits])
    std_target = torch.cat([torch.tensor(TARGETS[n][1]).expand(size) for n, size in splits])
    last = module.head
    with torch.no_grad():
        hidden = module.layers[1](module.layers[0](module.encoder(images))).double()  # (B, H)
        centred = hidden - hidden.mean(dim=0)
        _, _, v_t = torch.linalg.svd(centred, full_matrices=False)  # (B, H) right singular vectors
        basis = v_t[:N_COMPONENTS]  # (k, H)
        signs = torch.sign(basis.sum(dim=1, keepdim=True) + 1e-30)  # SVD sign ambiguity -> fixed
        mix = torch.randn(len(mean_target), N_COMPONENTS, generator=torch.Generator().manual_seed(seed))
        weight = mix.double() @ (basis * signs)  # (K, H)
        raw = centred @ weight.T  # (B, K), zero mean over the batch
        gain = std_target.double() / raw.std(dim=0).clamp_min(1e-12)
        weight = weight * gain[:, None]
        bias = mean_target.double() - hidden.mean(dim=0) @ weight.T
        last.weight.copy_(_round_sig(weight.float(), 3))
        last.bias.copy_(torch.round(bias.float() * 1e4) / 1e4)


def build_demo_modules(seed: int = 0, width: int = 64) -> tuple[ResnetRegressor, ResnetRegressor]:
    """The calibrated demo (coarse, expression) regressors; E_e predicts expression + jaw (EMOCA-v2)."""
    images = torch.from_numpy(to_model_input(calibration_batch(8, seed)))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        modules = build_emoca("jaw", width)
    for module, splits in (
        (modules.coarse, COARSE_SPLITS),
        (modules.expression, expression_splits("jaw")),
    ):
        calibrate_batchnorm(module, images)
        _calibrate_head(module, images, splits, seed)
    return modules.coarse, modules.expression


def build_demo_encoders(out_dir: Path, seed: int = 0, width: int = 64) -> list[Path]:
    """Write the two demo ONNX encoders + their ``manifest.json`` (sha256s) into ``out_dir``.

    width: ResNet base width; 64 is the EMOCA architecture (smaller only for fast tests).
    """
    from hdtf3d.encoders.emoca import EmocaModules

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    coarse, expression = build_demo_modules(seed, width)
    entries = export_pair(
        EmocaModules(coarse, expression, "jaw"),
        out_dir,
        DEMO_FILES,
        {
            "demo": True,
            "licence": "MIT (hdtf3d); weights are seeded random numbers",
            "description": f"{DEMO_NOTE}: EMOCA-v2 architecture, seed {seed}",
            "fix": "hdtf3d assets build-demo --encoders-only",
            "seed": seed,
        },
        {"hdtf3d.demo": "true", "hdtf3d.note": DEMO_NOTE, "hdtf3d.seed": str(seed)},
    )
    write_manifest(out_dir, entries)
    return [out_dir / name for name in DEMO_FILES]


def demo_output_stats(path: Path, count: int = 6, seed: int = 1) -> dict[str, tuple[float, float]]:
    """(mean |x|, max |x|) of each output of an encoder ONNX file on calibration images (for checks)."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    images = to_model_input(calibration_batch(count, seed))
    names = [o.name for o in session.get_outputs()]
    outputs = session.run(names, {"image": images})
    stats = {}
    for name, value in zip(names, outputs, strict=True):
        stats[name] = (float(np.mean(np.abs(value))), float(np.max(np.abs(value))))
    return stats

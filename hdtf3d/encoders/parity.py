"""Parity of a fast encoder precision with fp32, measured on real face crops and cached.

When a precision is first used for a set of encoder files, both encoders run in fp32 (onnxruntime,
CPU: the reference) and in that precision on ``realcrops.parity_crops()`` (32 real crops, odd
frames of the demo clip), and per output ``encoder/output`` the record stores

- ``rel_rms``: RMS(fast - fp32) / RMS(fp32) over crops and dimensions (what ``auto`` is gated on);
- ``err_over_spread``: mean over dimensions of RMS(fast - fp32) / std(fp32 across the crops), i.e.
  how much of the crop-to-crop variation the error amounts to (random demo weights vary little
  across crops, so this is large for them; with real weights it is the figure to watch);
- ``max_abs``: the largest absolute difference.

The record is printed (one line on stderr) and cached in ``<cache>/hdtf3d/parity/<key>.json``, the
key being a sha256 over the encoder files' sha256s (fp32 and, for int8, the int8 files), the
precision, the runtime and its version. Shards store it (``encoder_runtime.parity``) and ``hdtf3d
assets check`` lists the cached records.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.encoders.preprocess import to_model_input
from hdtf3d.encoders.realcrops import DEMO_CLIP, describe_clip, parity_crops

FORMAT = "hdtf3d-parity/1"
DEFAULT_TOLERANCE = 0.15  #: auto accepts a precision when every output's rel_rms is at most this

Runner = Callable[[np.ndarray], dict[str, dict[str, np.ndarray]]]  # images -> {encoder: {output: (B, K)}}


def parity_dir() -> Path:
    from hdtf3d.assets.registry import cache_root

    return cache_root() / "parity"


def parity_key(file_shas: dict[str, str], precision: str, runtime: str) -> str:
    """Cache key: sha256 over the encoder files' sha256s, the precision and 'runtime version'."""
    blob = json.dumps(
        {"files": dict(sorted(file_shas.items())), "precision": precision, "runtime": runtime}, sort_keys=True
    ).encode()
    return hashlib.sha256(blob).hexdigest()[:24]


def compare(
    reference: dict[str, dict[str, np.ndarray]], fast: dict[str, dict[str, np.ndarray]]
) -> dict[str, Any]:
    """Per-output error figures (see the module docstring) of ``fast`` against ``reference``."""
    out: dict[str, Any] = {}
    for enc, outputs in reference.items():
        for name, ref in outputs.items():
            ref64, got = ref.astype(np.float64), fast[enc][name].astype(np.float64)
            err = got - ref64
            rms_ref = float(np.sqrt(np.mean(ref64**2)))
            spread = ref64.std(axis=0)
            per_dim = np.sqrt(np.mean(err**2, axis=0))
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(spread > 0, per_dim / spread, np.where(per_dim > 0, np.inf, 0.0))
            out[f"{enc}/{name}"] = {
                "rel_rms": float(np.sqrt(np.mean(err**2)) / rms_ref) if rms_ref > 0 else float("nan"),
                "err_over_spread": float(np.mean(ratio)),
                "max_abs": float(np.max(np.abs(err))),
            }
    return out


def measure(reference: Runner, fast: Runner, clip: Path = DEMO_CLIP) -> dict[str, Any]:
    """Run both on the parity crops of ``clip``: ``{"crops": ..., "outputs": compare(...)}``."""
    frames, crops = parity_crops(clip)
    images = to_model_input(crops)
    return {"crops": describe_clip(clip, frames), "outputs": compare(reference(images), fast(images))}


def summarise(record: dict[str, Any], tolerance: float) -> dict[str, Any]:
    """``record`` plus worst_rel_rms, worst_output, tolerance and within_tolerance."""
    rel = {k: v["rel_rms"] for k, v in record["outputs"].items()}
    worst = max(rel, key=lambda k: -1.0 if not np.isfinite(rel[k]) else rel[k])
    finite = all(np.isfinite(v) for v in rel.values())
    return {
        **record,
        "worst_output": worst,
        "worst_rel_rms": rel[worst],
        "tolerance": tolerance,
        "within_tolerance": bool(finite and rel[worst] <= tolerance),
    }


def cached(key: str, make: Callable[[], dict[str, Any]], tolerance: float) -> dict[str, Any]:
    """``summarise``d record cached under ``key``, or ``make()`` measured now, stored and printed."""
    path = parity_dir() / f"{key}.json"
    try:
        record = json.loads(path.read_text())
        if isinstance(record, dict) and record.get("format") == FORMAT:
            return summarise(record, tolerance)
    except (OSError, json.JSONDecodeError):
        pass
    record = {"format": FORMAT, **make()}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, path)
    except OSError as err:  # an unwritable cache only costs measuring again next time
        print(f"hdtf3d: parity not cached ({err})", file=sys.stderr)
    out = summarise(record, tolerance)
    print(f"hdtf3d: {line(out)}", file=sys.stderr)
    return out


def line(record: dict[str, Any]) -> str:
    """One-line summary of a parity record."""
    return (
        f"parity {record['precision']} ({record['runtime']}) vs fp32 on {len(record['crops']['frames'])} "
        f"real crops: worst rel RMS {record['worst_rel_rms']:.3g} ({record['worst_output']}), tolerance "
        f"{record['tolerance']:g}: {'within' if record['within_tolerance'] else 'NOT within'}"
    )


def cached_records() -> list[dict[str, Any]]:
    """Every parity record in the cache (for ``hdtf3d assets check``)."""
    out = []
    for path in sorted(parity_dir().glob("*.json")):
        try:
            record = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if isinstance(record, dict) and record.get("format") == FORMAT:
            out.append({**record, "cache_file": str(path)})
    return out


#: the issue's bar for a fast precision on the values a shard stores (after fitting and smoothing)
STORED_TOLERANCES = {"expression": 0.02, "pose_jaw": 0.02, "rotation_deg": 0.1, "translation_of_depth": 0.001}


def stored_value_parity(ref: dict[str, np.ndarray], fast: dict[str, np.ndarray]) -> dict[str, float]:
    """How far a fast precision moves the stored values of one clip from fp32's.

    ref / fast: ``expression (N, 50)``, ``pose_jaw (N, 3)``, ``cam_rotation (N, 3)`` axis-angle,
    ``cam_translation (N, 3)`` metres, of the same frames. Returns, over the frames finite in both:
    ``expression`` and ``pose_jaw``: mean over dimensions of RMS(fast - ref) / std(ref over the clip);
    ``rotation_deg``: largest angle of R_fast R_ref^T; ``translation_of_depth``: largest
    |t_fast - t_ref| / t_ref.z. Compare with ``STORED_TOLERANCES``.
    """
    from scipy.spatial.transform import Rotation

    out: dict[str, float] = {}
    for name in ("expression", "pose_jaw"):
        a, b = np.asarray(ref[name], np.float64), np.asarray(fast[name], np.float64)
        ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
        spread = a[ok].std(axis=0)
        err = np.sqrt(np.mean((b[ok] - a[ok]) ** 2, axis=0))
        out[name] = float(np.mean(err[spread > 0] / spread[spread > 0])) if ok.any() else float("nan")
    ra, rb = np.asarray(ref["cam_rotation"], np.float64), np.asarray(fast["cam_rotation"], np.float64)
    ta, tb = np.asarray(ref["cam_translation"], np.float64), np.asarray(fast["cam_translation"], np.float64)
    ok = np.isfinite(ra).all(1) & np.isfinite(rb).all(1) & np.isfinite(ta).all(1) & np.isfinite(tb).all(1)
    if not ok.any():
        return out | {"rotation_deg": float("nan"), "translation_of_depth": float("nan")}
    delta = Rotation.from_rotvec(rb[ok]) * Rotation.from_rotvec(ra[ok]).inv()
    out["rotation_deg"] = float(np.degrees(delta.magnitude()).max())
    out["translation_of_depth"] = float((np.linalg.norm(tb[ok] - ta[ok], axis=1) / np.abs(ta[ok, 2])).max())
    return out

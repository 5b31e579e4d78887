"""The PNG plots of ``hdtf3d report``: per clip a timeline, and a dataset overview.

Per clip (``<clip>_timeline.png``): the camera-fit residual with low-confidence and interpolated frames
shaded, face found; raw (encoder) vs smoothed expression ψ and jaw where the shard stores the raw
values; per-frame velocity with one y-axis per unit (the schema's ``unit``). Overview
(``overview.png``): residual box plot per clip and face-found ratio bars.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.shards.reader import Shard

#: parameter groups whose frame-to-frame velocity is reported (jitter)
JITTER_COLUMNS = ("expression", "pose_jaw", "cam_rotation", "cam_translation")
#: (smoothed column, raw column) pairs: the raw values are the encoder's, before fit and smoothing
RAW_VS_SMOOTHED = (("expression", "expression_encoder"), ("pose_jaw", "pose_jaw_encoder"))
SHADES = (("low_confidence", "#f0a030", "low confidence"), ("interpolated", "#3070f0", "interpolated"))


def velocity(values: np.ndarray) -> np.ndarray:
    """Per-frame velocity magnitude (N-1,) of values (N, ...) (NaN where a frame is missing)."""
    return np.linalg.norm(np.diff(values.reshape(values.shape[0], -1), axis=0), axis=1)


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of the runs of True in ``mask`` (N,) (stop exclusive)."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True))


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shade(ax: Any, shard: Shard, t: np.ndarray) -> None:
    """Shade runs of low-confidence / interpolated frames (one frame period wide each)."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    for column, color, label in SHADES:
        for k, (a, b) in enumerate(runs(shard.array(column).astype(bool))):
            ax.axvspan(t[a], t[b - 1] + dt, color=color, alpha=0.25, lw=0, label=label if k == 0 else None)


def _raw_vs_smoothed(ax: Any, shard: Shard, t: np.ndarray, smoothed: str, raw: str) -> None:
    unit = shard.schema.column(smoothed).unit
    smooth = shard.array(smoothed).astype(np.float64).reshape(shard.num_frames, -1)
    if smoothed == "pose_jaw":  # the jaw's opening angle
        smooth, label = np.linalg.norm(smooth, axis=1, keepdims=True), "|jaw| (rad)"
    else:
        smooth, label = smooth[:, :3], f"{smoothed}[0:3] ({unit})"
    ax.plot(t, smooth, lw=1.2)
    if raw in shard.table.column_names and shard.table.column(raw).null_count < shard.num_frames:
        values = shard.array(raw).astype(np.float64).reshape(shard.num_frames, -1)
        values = np.linalg.norm(values, axis=1, keepdims=True) if smoothed == "pose_jaw" else values[:, :3]
        ax.plot(t, values, lw=0.6, ls=":", color="k")
        ax.set_title(f"{smoothed}: raw encoder (dotted) vs smoothed", fontsize=8)
    else:
        ax.set_title(f"{smoothed} smoothed (raw encoder values not stored in this shard)", fontsize=8)
    ax.set_ylabel(label, fontsize=8)


def plot_clip(shard: Shard, out_dir: Path) -> list[Path]:
    """Write the clip's timeline PNG into out_dir; returns its path in a list."""
    plt = _pyplot()
    t = shard.array("timestamp_s").astype(np.float64)
    by_unit: dict[str, list[str]] = {}
    for c in JITTER_COLUMNS:
        by_unit.setdefault(shard.schema.column(c).unit, []).append(c)
    rows = 2 + len(RAW_VS_SMOOTHED) + len(by_unit)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 1.9 * rows), sharex=True)
    axes[0].plot(t, shard.array("reprojection_px"), lw=0.8, color="k", label="reprojection (RMS)")
    axes[0].plot(t, shard.array("lip_residual_px"), lw=0.8, color="tab:red", label="inner lips (mean)")
    _shade(axes[0], shard, t)
    axes[0].set_ylabel("residual (px)", fontsize=8)
    if axes[0].get_legend_handles_labels()[1]:
        axes[0].legend(loc="upper right", fontsize=7)
    axes[1].fill_between(t, shard.array("face_found").astype(float), step="mid", alpha=0.5)
    axes[1].set_ylabel("face found", fontsize=8)
    axes[1].set_yticks([0, 1])
    for ax, (smoothed, raw) in zip(axes[2:], RAW_VS_SMOOTHED, strict=False):
        _raw_vs_smoothed(ax, shard, t, smoothed, raw)
    for ax, (unit, columns) in zip(axes[2 + len(RAW_VS_SMOOTHED) :], sorted(by_unit.items()), strict=True):
        for c in columns:
            ax.plot(t[1:], velocity(shard.array(c).astype(np.float64)), lw=0.7, label=c)
        ax.set_ylabel(f"|velocity| ({unit}/frame)", fontsize=8)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time (s)")
    clip_id = str(shard.metadata["clip_id"])
    fig.suptitle(clip_id)
    fig.tight_layout()
    path = out_dir / f"{clip_id}_timeline.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return [path]


def plot_overview(residuals: dict[str, np.ndarray], face_ratio: dict[str, float], out_dir: Path) -> Path:
    """Residual box plot per clip (finite values) and face-found ratio bars: ``out_dir/overview.png``."""
    plt = _pyplot()
    clips = sorted(face_ratio)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(6, 0.5 * len(clips) + 3), 6), sharex=True)
    data = [residuals[c][np.isfinite(residuals[c])] for c in clips]
    top.boxplot([d if d.size else [np.nan] for d in data], showfliers=True)
    top.set_ylabel("residual (px)")
    top.set_title("camera-fit residual per clip")
    bottom.bar(range(1, len(clips) + 1), [face_ratio[c] for c in clips])
    bottom.set_ylim(0, 1)
    bottom.set_ylabel("face-found ratio")
    bottom.set_xticks(range(1, len(clips) + 1), clips, rotation=60, ha="right", fontsize=7)
    fig.tight_layout()
    path = out_dir / "overview.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path

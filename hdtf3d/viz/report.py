"""`hdtf3d report`: per-clip and overall QA numbers, PNG plots and one static index.html."""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.errors import ShardError
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.reader import Shard, read_shard

#: parameter groups whose frame-to-frame velocity is reported (jitter)
JITTER_COLUMNS = ("expression", "pose_jaw", "cam_rotation", "cam_translation")


def velocity(values: np.ndarray) -> np.ndarray:
    """Per-frame velocity magnitude (N-1,) of values (N, D) (NaN where a frame is missing)."""
    return np.linalg.norm(np.diff(values.reshape(values.shape[0], -1), axis=0), axis=1)


def _nanstat(fn: Any, x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(fn(x)) if x.size else None


def clip_numbers(shard: Shard) -> dict[str, Any]:
    """QA numbers for one clip (JSON-serialisable)."""
    found = shard.array("face_found").astype(bool)
    res = shard.array("reprojection_px").astype(np.float64)
    score = shard.array("det_score").astype(np.float64)
    stats = shard.metadata.get("stats", {})
    out: dict[str, Any] = {
        "clip_id": shard.metadata["clip_id"],
        "frames": shard.num_frames,
        "face_found_ratio": float(found.mean()) if found.size else 0.0,
        "interpolated_frames": int(shard.array("interpolated").sum()),
        "low_confidence_frames": int(shard.array("low_confidence").sum()),
        "residual_median_px": _nanstat(np.median, res),
        "residual_p95_px": _nanstat(lambda a: np.percentile(a, 95), res),
        "det_score_mean": _nanstat(np.mean, score),
        "demo_assets": bool(shard.metadata.get("demo_assets")),
        "jitter_before_after": {
            "raw": stats.get("jitter_raw"),
            "smoothed": stats.get("jitter_smoothed"),
            "units": stats.get("jitter_units"),
        },
        "velocity_mean": {
            c: _nanstat(np.mean, velocity(shard.array(c).astype(np.float64))) for c in JITTER_COLUMNS
        },
    }
    return out


def plot_clip(shard: Shard, out_dir: Path) -> list[Path]:
    """Write the clip's PNG plots into out_dir; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = shard.array("timestamp_s").astype(np.float64)
    paths = []
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    axes[0].plot(t, shard.array("reprojection_px"), lw=0.8)
    axes[0].set_ylabel("residual px")
    axes[1].plot(t, shard.array("det_score"), lw=0.8, label="detection score")
    axes[1].plot(t, shard.array("face_found").astype(float), lw=0.8, label="face found")
    axes[1].plot(t, shard.array("interpolated").astype(float) * 0.5, lw=0.8, label="interpolated (0.5)")
    axes[1].legend(loc="lower right", fontsize=7)
    for c in JITTER_COLUMNS:
        axes[2].plot(t[1:], velocity(shard.array(c).astype(np.float64)), lw=0.7, label=c)
    axes[2].set_yscale("symlog", linthresh=1e-4)
    axes[2].set_ylabel("|velocity| / frame")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="upper right", fontsize=7)
    clip_id = str(shard.metadata["clip_id"])
    fig.suptitle(clip_id)
    fig.tight_layout()
    p = out_dir / f"{clip_id}_timeline.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths.append(p)
    return paths


def _overall(clips: list[dict[str, Any]]) -> dict[str, Any]:
    frames = sum(c["frames"] for c in clips)
    meds = [c["residual_median_px"] for c in clips if c["residual_median_px"] is not None]
    return {
        "clips": len(clips),
        "frames": frames,
        "face_found_ratio": (sum(c["face_found_ratio"] * c["frames"] for c in clips) / frames)
        if frames
        else 0.0,
        "residual_median_px_median_over_clips": float(np.median(meds)) if meds else None,
        "demo_assets_used": any(c["demo_assets"] for c in clips),
    }


def write_report(shard_dir: Path, out_dir: Path) -> dict[str, Any]:
    """Report for every shard of the dataset folder shard_dir: out_dir/index.html, report.json, PNG plots."""
    paths = ShardLayout.of(shard_dir).shards()
    if not paths:
        raise ShardError(shard_dir, "no shards (frames/*.parquet) to report on")
    out_dir.mkdir(parents=True, exist_ok=True)
    clips = []
    for path in paths:
        shard = read_shard(path)
        numbers = clip_numbers(shard)
        numbers["plots"] = [p.name for p in plot_clip(shard, out_dir)]
        clips.append(numbers)
    report = {"overall": _overall(clips), "clips": clips}
    (out_dir / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    (out_dir / "index.html").write_text(_html(report))
    return report


def _fmt(v: Any) -> str:
    return f"{v:.3f}" if isinstance(v, float) else html.escape(str(v))


def _html(report: dict[str, Any]) -> str:
    ov = report["overall"]
    rows = "".join(
        f"<tr><td>{html.escape(c['clip_id'])}</td><td>{c['frames']}</td><td>{_fmt(c['face_found_ratio'])}</td>"
        f"<td>{_fmt(c['residual_median_px'])}</td><td>{_fmt(c['residual_p95_px'])}</td>"
        f"<td>{_fmt(c['jitter_before_after']['raw'])} → "
        f"{_fmt(c['jitter_before_after']['smoothed'])}</td></tr>"
        for c in report["clips"]
    )
    plots = "".join(
        f"<h3>{html.escape(c['clip_id'])}</h3>"
        + "".join(f'<img src="{html.escape(p)}" width="800">' for p in c["plots"])
        for c in report["clips"]
    )
    demo = (
        (
            "<p style='color:#b00'><b>Demo assets were used: shape/expression/albedo/light are NOT "
            "meaningful.</b></p>"
        )
        if ov["demo_assets_used"]
        else ""
    )
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>hdtf3d report</title></head><body>"
        f"<h1>hdtf3d report</h1>{demo}<p>{ov['clips']} clips, {ov['frames']} frames, face found "
        f"{100 * ov['face_found_ratio']:.1f} %, median residual "
        f"{_fmt(ov['residual_median_px_median_over_clips'])} px"
        "</p><table border='1' cellpadding='4'><tr><th>clip</th><th>frames</th><th>face ratio</th>"
        "<th>residual median px</th><th>p95 px</th><th>jitter raw → smoothed</th></tr>"
        f"{rows}</table>{plots}</body></html>"
    )

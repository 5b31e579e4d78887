"""`hdtf3d report`: per-clip and overall QA numbers, plots, worst-frame pictures and one static index.html.

For a dataset folder: a dataset overview (residual box plot per clip, face-found bars), the failures of
the run (``_failures.jsonl``), and per clip a timeline (residual with low-confidence and interpolated
frames shaded, raw vs smoothed ψ/jaw, velocities with one y-axis per unit) and a contact sheet of the
worst frames by residual with the overlay drawn. The same numbers go to ``report.json``.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hdtf3d.clip_ids import clip_id_problem
from hdtf3d.errors import HDTF3DError, ShardError
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.reader import Shard, file_metadata, open_parquet, read_shard
from hdtf3d.viz.report_plots import JITTER_COLUMNS, plot_clip, plot_overview, velocity

if TYPE_CHECKING:
    from hdtf3d.face_model.loaded import FaceAssets

__all__ = ["clip_numbers", "load_failures", "velocity", "write_report"]


def _nanstat(fn: Any, x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(fn(x)) if x.size else None


def clip_numbers(shard: Shard) -> dict[str, Any]:
    """QA numbers for one clip (JSON-serialisable; a value not measured is null)."""
    found = shard.array("face_found").astype(bool)
    res = shard.array("reprojection_px").astype(np.float64)
    stats = shard.metadata.get("stats")
    stats = stats if isinstance(stats, dict) else {}
    return {
        "clip_id": shard.metadata["clip_id"],
        "frames": shard.num_frames,
        "face_found_ratio": float(found.mean()) if found.size else 0.0,
        "interpolated_frames": int(shard.array("interpolated").sum()),
        "low_confidence_frames": int(shard.array("low_confidence").sum()),
        "residual_median_px": _nanstat(np.median, res),
        "residual_p95_px": _nanstat(lambda a: np.percentile(a, 95), res),
        "lip_residual_median_px": _nanstat(np.median, shard.array("lip_residual_px").astype(np.float64)),
        "lip": stats.get("lip"),  # the landmark fit's lip figures (hdtf3d.fitting.lip_metrics), if any
        #: audio-video offset (hdtf3d.quality.av_offset; shards before schema 2.1 have none: null)
        "av_offset": stats.get("av_offset") if isinstance(stats.get("av_offset"), dict) else None,
        #: which segment of its source interval the clip is (hdtf3d.quality.segments; before 2.1: null)
        "shot": stats.get("shots") if isinstance(stats.get("shots"), dict) else None,
        "demo_assets": bool(shard.metadata.get("demo_assets")),
        "jitter_before_after": {
            "raw": stats.get("jitter_raw"),
            "smoothed": stats.get("jitter_smoothed"),
            "units": stats.get("jitter_units"),
        },
        "velocity_mean": {
            c: _nanstat(np.mean, velocity(shard.array(c).astype(np.float64))) for c in JITTER_COLUMNS
        },
        "velocity_units": {c: f"{shard.schema.column(c).unit}/frame" for c in JITTER_COLUMNS},
    }


def load_failures(layout: ShardLayout) -> list[dict[str, Any]]:
    """The rows of the folder's ``_failures.jsonl`` (empty when there is none); ShardError for a bad line,
    a link (never followed), a FIFO or device, a file or line beyond the bounds of untrusted JSON."""
    from hdtf3d.bounded_json import read_json_lines

    rows = []
    try:
        for _number, row in read_json_lines(layout.failures):
            if isinstance(row, HDTF3DError):
                raise row
            rows.append(row if isinstance(row, dict) else {"row": row})
    except FileNotFoundError:
        return []
    return rows


def report_clip_id(path: Path, meta: dict[str, Any]) -> str:
    """The footer's ``clip_id`` (``meta``: the footer of the shard ``path``), which names the report's
    files: it must be a valid clip id (one plain name: never ``../x`` or ``/x``) and the file's own
    stem, else ShardError."""
    clip_id = meta.get("clip_id")
    problem = clip_id_problem(clip_id)
    if problem is None and clip_id != path.stem:
        problem = f"is not the file's own name {path.stem!r}"
    if problem is not None:
        raise ShardError(path, f"footer clip_id {str(clip_id)[:80]!r} {problem}: not reported on")
    return str(clip_id)


def _clear_links(out_dir: Path, names: list[str]) -> None:
    """Remove symbolic links where the report writes ``names`` (writes go into ``out_dir``, never through
    a link out of it)."""
    for name in names:
        path = out_dir / name
        if path.is_symlink():
            path.unlink()


def _overall(clips: list[dict[str, Any]], failures: list[dict[str, Any]]) -> dict[str, Any]:
    frames = sum(c["frames"] for c in clips)
    meds = [c["residual_median_px"] for c in clips if c["residual_median_px"] is not None]
    return {
        "clips": len(clips),
        "frames": frames,
        "failed_clips": len(failures),
        "face_found_ratio": (sum(c["face_found_ratio"] * c["frames"] for c in clips) / frames)
        if frames
        else 0.0,
        "residual_median_px_median_over_clips": float(np.median(meds)) if meds else None,
        "demo_assets_used": any(c["demo_assets"] for c in clips),
    }


def write_report(
    shard_dir: Path, out_dir: Path, face: FaceAssets | None = None, face_sha256: str | None = None
) -> dict[str, Any]:
    """Report on every shard of the dataset folder ``shard_dir``: out_dir/index.html, report.json, PNGs.

    ``face`` (with its ``face_sha256``): the face model, to draw the projected landmarks on the
    worst-frame sheets of shards made with that same model.
    """
    from hdtf3d.viz.report_sheet import worst_frames_sheet

    layout = ShardLayout.of(shard_dir)
    paths = layout.shards()
    failures = load_failures(layout)
    if not paths and not failures:
        raise ShardError(shard_dir, "no shards (frames/*.parquet) and no failures to report on")
    clips, residuals = [], {}
    ids = [report_clip_id(p, file_metadata(open_parquet(p), p)) for p in paths]  # before any write
    out_dir.mkdir(parents=True, exist_ok=True)
    _clear_links(out_dir, ["overview.png", "report.json", "index.html",
                           *(f"{c}_{kind}.png" for c in ids for kind in ("timeline", "worst"))])  # fmt: skip
    for path in paths:
        shard = read_shard(path)
        report_clip_id(path, shard.metadata)
        numbers = clip_numbers(shard)
        numbers["plots"] = [p.name for p in plot_clip(shard, out_dir)]
        sheet, caption = worst_frames_sheet(shard, out_dir, face, face_sha256)
        numbers["worst_frames"] = {"picture": sheet.name if sheet else None, "caption": caption}
        residuals[numbers["clip_id"]] = shard.array("reprojection_px").astype(np.float64)
        clips.append(numbers)
    overview = plot_overview(residuals, {c["clip_id"]: c["face_found_ratio"] for c in clips}, out_dir)
    report = {"overall": _overall(clips, failures), "overview": overview.name if clips else None,
              "failures": failures, "clips": clips}  # fmt: skip
    (out_dir / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True, allow_nan=False))
    (out_dir / "index.html").write_text(_html(report))
    return report


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    return f"{v:.3f}" if isinstance(v, float) else html.escape(str(v))


def _failures_html(failures: list[dict[str, Any]]) -> str:
    if not failures:
        return "<h2>Failures</h2><p>none</p>"
    keys = sorted({k for row in failures for k in row} - {"clip_id"})
    head = "".join(f"<th>{html.escape(k)}</th>" for k in ["clip_id", *keys])
    rows = "".join(
        "<tr>" + "".join(f"<td>{_fmt(row.get(k))}</td>" for k in ["clip_id", *keys]) + "</tr>"
        for row in failures
    )
    table = f"<table border='1' cellpadding='4'><tr>{head}</tr>{rows}</table>"
    return f"<h2>Failures ({len(failures)})</h2>{table}"


def _av_offset_cell(offset: dict[str, Any] | None) -> str:
    """'+0.19 (0.26)' (audio late by 0.19 frame), the reason it was not measured, or 'n/a'."""
    if offset is None:
        return "n/a"
    if offset.get("offset_frames") is None:
        return html.escape(f"not measured: {offset.get('reason')}")
    return f"{offset['offset_frames']:+.2f} ({_fmt(offset.get('confidence'))})"


def _shot_cell(shot: dict[str, Any] | None) -> str:
    """'1 of 2 from frame 100 (image 0.36)' for a clip split from its source interval, 'whole' for an
    interval without cut, 'n/a' before schema 2.1."""
    if shot is None:
        return "n/a"
    if shot.get("segments", 1) == 1:
        return "whole"
    cut = next((c for c in shot.get("cuts", []) if c.get("frame") == shot.get("first_frame")), None)
    why = f" ({cut.get('source')} {_fmt(cut.get('score'))})" if cut else ""
    where = f"{shot.get('index')} of {shot.get('segments')} from frame {shot.get('first_frame')}"
    return html.escape(where) + why


def _html(report: dict[str, Any]) -> str:
    ov = report["overall"]
    rows = "".join(
        f"<tr><td>{html.escape(c['clip_id'])}</td><td>{c['frames']}</td>"
        f"<td>{_fmt(c['face_found_ratio'])}</td>"
        f"<td>{_fmt(c['residual_median_px'])}</td><td>{_fmt(c['residual_p95_px'])}</td>"
        f"<td>{c['low_confidence_frames']}</td><td>{c['interpolated_frames']}</td>"
        f"<td>{_fmt(c['jitter_before_after']['raw'])} → "
        f"{_fmt(c['jitter_before_after']['smoothed'])}</td><td>{_av_offset_cell(c['av_offset'])}</td>"
        f"<td>{_shot_cell(c['shot'])}</td></tr>"
        for c in report["clips"]
    )
    clips = "".join(
        f"<h3>{html.escape(c['clip_id'])}</h3>"
        + "".join(f'<img src="{html.escape(p)}" width="800"><br>' for p in c["plots"])
        + (f'<img src="{html.escape(c["worst_frames"]["picture"])}" width="1120"><br>'
           if c["worst_frames"]["picture"] else "")
        + f"<p><i>worst frames: {html.escape(c['worst_frames']['caption'])}</i></p>"
        for c in report["clips"]
    )  # fmt: skip
    demo = (
        "<p style='color:#b00'><b>Demo assets were used: shape/expression/albedo/light are NOT "
        "meaningful.</b></p>"
        if ov["demo_assets_used"]
        else ""
    )
    overview = (
        f'<h2>Dataset overview</h2><img src="{report["overview"]}" width="800">' if report["overview"] else ""
    )
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>hdtf3d report</title></head><body>"
        f"<h1>hdtf3d report</h1>{demo}<p>{ov['clips']} clips, {ov['frames']} frames, {ov['failed_clips']} "
        f"failed clips, face found {100 * ov['face_found_ratio']:.1f} %, median residual "
        f"{_fmt(ov['residual_median_px_median_over_clips'])} px</p>{overview}"
        f"{_failures_html(report['failures'])}"
        "<h2>Clips</h2><table border='1' cellpadding='4'><tr><th>clip</th><th>frames</th><th>face ratio</th>"
        "<th>residual median px</th><th>p95 px</th><th>low confidence</th><th>interpolated</th>"
        "<th>jitter raw → smoothed</th><th>audio-video offset, frames (confidence)</th>"
        "<th>shot (cut: source, score)</th></tr>"
        f"{rows}</table>{clips}</body></html>"
    )

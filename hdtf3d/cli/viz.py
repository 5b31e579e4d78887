"""CLI: ``hdtf3d render`` (overlay video / contact sheet) and ``hdtf3d report`` (plots + index.html)."""

from __future__ import annotations

from pathlib import Path

import click

from hdtf3d.cli.common import assets_option, emit_json, exit_codes, one_line_errors
from hdtf3d.errors import HDTF3DError


@click.command(
    "render",
    help=(
        "Watch a shard. Without --video: the posed face model itself, one video frame per shard row at "
        "the shard's fps, drawn with a software rasteriser (shaded triangles, numpy + OpenCV) in the "
        "shard's camera (--view camera: the head moves as tracked, or as animate resampled it) or a "
        "fixed front view (--view front: head pose left out); works for tracked shards and animate "
        "output. With --video (the shard's source): side by side, the source with detected MediaPipe "
        "landmarks (green), the fitted model's projected landmarks (magenta) and wireframe (blue) on the "
        "left, the shaded model in the shard's camera on the right; frames flagged interpolated (amber) "
        "or low-confidence (red) get a border and a tag. The shard's audio is muxed in (when --every is "
        "1).\n\n"
        "Examples: hdtf3d render anim.parquet -o anim.mp4; hdtf3d render shards/clip.parquet --video "
        "clip.mp4 -o overlay.mp4 --png-grid sheet.png\n\n"
        + exit_codes(0, 2, 3, 5, 6)
    ),
)
@click.argument("shard", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--video",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="The source video the shard was made from (side by side with the model).",
)
@click.option(
    "--view",
    type=click.Choice(["camera", "front"]),
    default="camera",
    show_default=True,
    help="Model view without --video: the shard's camera, or a fixed front view.",
)
@click.option(
    "-o",
    "--out",
    "out_video",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Overlay video to write (H.264 mp4).",
)
@click.option(
    "--png-grid",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write a contact sheet of 12 evenly spaced frames (PNG).",
)
@click.option(
    "--every",
    type=click.IntRange(1, 10_000),
    default=1,
    show_default=True,
    help="Render every K-th frame only.",
)
@assets_option
@click.option("--json", "as_json", is_flag=True, help="Machine-readable result.")
@one_line_errors
def render_command(
    shard: Path,
    video: Path | None,
    view: str,
    out_video: Path | None,
    png_grid: Path | None,
    every: int,
    assets_dir: Path | None,
    as_json: bool,
) -> None:
    from hdtf3d.assets.registry import resolve_assets
    from pipelines.render import render_shard

    if out_video is None and png_grid is None:
        raise HDTF3DError(None, "nothing to do: give -o OUT.mp4 and/or --png-grid SHEET.png")
    res = render_shard(shard, video, resolve_assets(assets_dir), out_video, png_grid, every, view=view)
    payload = {
        "video": str(res.video_path) if res.video_path else None,
        "png_grid": str(res.png_path) if res.png_path else None,
        "frames": res.frames_written,
    }
    if as_json:
        emit_json(payload)
    else:
        click.echo(
            f"wrote {payload['video'] or '-'} ({res.frames_written} frames), "
            f"grid {payload['png_grid'] or '-'}"
        )


@click.command(
    "report",
    help=(
        "QA report for a dataset folder, as PNGs, one static OUT/index.html (no server) and the same "
        "numbers in OUT/report.json: a dataset overview (residual box plot per clip, face-found bars); the "
        "run's failures (_failures.jsonl); per clip a timeline (residual with low-confidence and "
        "interpolated frames shaded, face found, raw vs smoothed expression and jaw, velocities with one "
        "y-axis per unit) and a contact sheet of the worst frames by residual with the overlay drawn "
        "(decoded again from the source video; the model's projected landmarks too when the face model "
        "that made the shard is installed).\n\n"
        + exit_codes(0, 2, 6)
    ),
)
@click.argument("shards", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "-o",
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Report directory.",
)
@click.option("--json", "as_json", is_flag=True, help="Print report.json on stdout too.")
@assets_option
@one_line_errors
def report_command(shards: Path, out_dir: Path, as_json: bool, assets_dir: Path | None) -> None:
    from hdtf3d.assets.registry import resolve_assets
    from hdtf3d.errors import AssetError
    from hdtf3d.face_model.loaded import load_face_assets
    from hdtf3d.viz.report import write_report

    face, sha = None, None
    try:  # only to draw the projected model on the worst-frame sheets; the report works without it
        assets = resolve_assets(assets_dir)
        face = load_face_assets(assets.path("face_model"), assets.path("mediapipe_embedding"))
        sha = assets.describe()["face_model"]["sha256"]
    except AssetError as err:
        click.echo(f"hdtf3d: note: no face model ({err}): worst-frame sheets show detected landmarks only",
                   err=True)  # fmt: skip
    report = write_report(shards, out_dir, face, sha)
    if as_json:
        emit_json(report)
    else:
        ov = report["overall"]
        click.echo(f"{ov['clips']} clips, {ov['frames']} frames -> {out_dir / 'index.html'}")


COMMANDS: list[click.Command] = [render_command, report_command]

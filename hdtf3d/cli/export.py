"""CLI: ``hdtf3d export`` — a dataset folder into the layouts audio-driven trainers read."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from hdtf3d.cli.common import assets_option, emit_json, exit_codes, one_line_errors
from hdtf3d.errors import EXIT_OK, EXIT_PROBLEMS


@click.command(
    "export",
    help=(
        "Write a dataset folder (made by `hdtf3d dataset` or `track`) in a third-party trainer's layout, "
        "resampled to --fps with the audio kept in sync (rotations interpolated by Slerp).\n\n"
        "--format vertices: VOCASET-style, as FaceFormer / CodeTalker / SelfTalk read it: "
        "OUT/vertices_npy/<seq>.npy (N, V*3) float32 face-model vertices (metres, head pose excluded), "
        "OUT/wav/<seq>.wav, OUT/templates.pkl {subject: (V, 3) neutral face with the clip's shape}, "
        "OUT/subjects_<split>.txt. A sequence is <subject>_<part>, its subject the clip id with '_' written "
        "'-' (RD_Radio34_0 -> RD-Radio34-0_01).\n\n"
        "--format flame-npz: OUT/flame/<seq>.npz with shape, expression, jaw/global/neck/eye pose, camera, "
        "fps, times and the masks face_found / fit_ok / interpolated / low_confidence, + OUT/wav/.\n\n"
        "Frames with no usable fit split a clip into parts (<subject>_01, _02, ...; parts shorter than "
        "--min-seconds are left out); frames the tracker's smoother filled are kept and marked "
        "(interpolated). OUT/export.json lists every sequence. See docs/export.md.\n\n"
        "Example: hdtf3d export shards/ --format vertices --fps 30 -o vocaset_hdtf/\n\n"
        + exit_codes(0, 1, 2, 5, 6, c0="every clip exported", c1="some clips could not be exported")
    ),
)
@click.argument("directory", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--format", "layout", required=True, type=click.Choice(["vertices", "flame-npz"]),
              help="Target layout (see above).")
@click.option("-o", "--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output folder (created if needed).")
@click.option("--fps", default="25", show_default=True, type=click.Choice(["25", "30", "60"]),
              help="Frame rate of the exported sequences (VOCASET's loaders expect 60 and take every 2nd).")
@click.option("--min-seconds", default=1.0, show_default=True, type=click.FloatRange(min=0.0),
              help="Shortest part of a split clip that is exported.")
@assets_option
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@one_line_errors
def export(directory: Path, layout: str, out_dir: Path, fps: str, min_seconds: float,
           assets_dir: Path | None, as_json: bool) -> None:
    from hdtf3d.assets.registry import resolve_assets
    from pipelines.export import ExportConfig, export_dataset

    config = ExportConfig(layout=layout, fps=float(fps), min_seconds=min_seconds)
    summary = export_dataset(directory, out_dir, resolve_assets(assets_dir), config)
    if as_json:
        emit_json(summary)
    else:
        click.echo(f"{len(summary['sequences'])} sequence(s), {summary['frames']} frames at {fps} fps from "
                   f"{summary['clips']} clip(s) -> {out_dir} ({layout}); "
                   f"{len(summary['dropped_short_parts'])} short part(s) left out")  # fmt: skip
        for f in summary["failed"]:
            click.echo(f"not exported: {f['error']}", err=True)
    sys.exit(EXIT_PROBLEMS if summary["failed"] else EXIT_OK)


COMMANDS: list[click.Command] = [export]

"""CLI: ``hdtf3d validate DIR [--json]`` and ``hdtf3d card DIR``."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from hdtf3d.cli.common import emit_json, one_line_errors
from hdtf3d.errors import EXIT_OK, EXIT_PROBLEMS, EXIT_USAGE, HDTF3DError
from hdtf3d.shards.validate import validate_dir


@click.command(
    "validate",
    help=(
        "Check a dataset folder (DIR/frames/*.parquet, DIR/audio/*.wav, DIR/_manifest.json, DIR/README.md; "
        "or a version-1 flat folder) before training: readable Parquet, schema and its version, file "
        "metadata, files vs _manifest.json (missing/extra), row counts, checksums, the manifest's copy of "
        "the footer facts (demo flag, assets, resolution, source, config hash, track summary), the "
        "dataset card, frame_index gaps/duplicates, "
        "monotonic timestamps, NaN/inf where a face was found or interpolated, physical ranges "
        "(rotations <= pi, focal > 0, landmarks near the image, scores in [0, 1]) and audio duration "
        "vs frames.\n\n"
        "Prints every problem as 'file: column: frame N: reason', then a summary line.\n\n"
        "Exit codes: 0 valid; 1 problems found; 2 usage or I/O error (e.g. DIR is not a directory)."
    ),
)
@click.argument("directory", metavar="DIR", type=click.Path(path_type=Path, file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print a machine-readable JSON report instead.")
@click.option(
    "--max-frames",
    type=int,
    default=20,
    show_default=True,
    help="Frames listed one by one per file, column and reason before the rest are counted (0: all).",
)
def validate(directory: Path, as_json: bool, max_frames: int) -> None:
    try:
        report = validate_dir(directory, max_frames=max_frames)
    except HDTF3DError as err:
        click.echo(f"hdtf3d: error: {err}", err=True)
        sys.exit(EXIT_USAGE)
    if as_json:
        emit_json(report.to_json())
    else:
        for problem in report.problems:
            click.echo(str(problem))
        click.echo(report.summary())
    sys.exit(EXIT_OK if report.ok else EXIT_PROBLEMS)


@click.command(
    "card",
    help=(
        "Rewrite the dataset card DIR/README.md from DIR/_manifest.json (hdtf3d track and dataset write it "
        "themselves; use this after editing the manifest by hand).\n\n"
        "Exit codes: 0 written; 2 usage or I/O error; 6 shard error (no or unreadable manifest, "
        "version-1 folder)."
    ),
)
@click.argument("directory", metavar="DIR", type=click.Path(path_type=Path, file_okay=False, exists=True))
@one_line_errors
def card(directory: Path) -> None:
    from hdtf3d.shards.card import write_card
    from hdtf3d.shards.layout import ShardLayout

    ShardLayout.for_writing(directory)
    click.echo(str(write_card(directory)))


COMMANDS: list[click.Command] = [validate, card]

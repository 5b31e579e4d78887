"""CLI for dataset folders: ``hdtf3d validate DIR``, ``migrate DIR_V1 -o DIR_V2``, ``card DIR``."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from hdtf3d.cli.common import emit_json, fail, one_line_errors
from hdtf3d.errors import EXIT_OK, EXIT_PROBLEMS, EXIT_USAGE, HDTF3DError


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
        "Exit codes: 0 valid; 1 problems found; 2 usage or I/O error (e.g. DIR is not a directory); "
        "130 interrupted (Ctrl-C)."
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
@one_line_errors
def validate(directory: Path, as_json: bool, max_frames: int) -> None:
    try:
        from hdtf3d.shards.validate import validate_dir

        report = validate_dir(directory, max_frames=max_frames)
    except HDTF3DError as err:
        fail(err.path, err.reason, EXIT_USAGE, as_json, type(err).__name__)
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


@click.command(
    "migrate",
    help=(
        "Convert a version-1 dataset folder (flat DIR/<clip>.parquet + DIR/<clip>.wav, made by hdtf3d 0.1) "
        "into a new version-2 folder OUT without re-tracking: frames/<clip>.parquet (nested "
        "matrices, units and descriptions in the field metadata), audio/<clip>.wav (copied as is), a "
        "version-2 _manifest.json (split, speaker and the other top-level keys kept) and the dataset card. "
        "Every value keeps its float32 bits; the footer gains migrated_from (the old file's sha256). "
        "DIR_V1 must validate first; OUT is validated before it appears (built in a hidden sibling "
        "folder, then renamed). The same DIR_V1 always gives a byte-identical OUT.\n\n"
        "Example: hdtf3d migrate shards_v1/ -o shards/\n\n"
        "Exit codes: 0 migrated; 2 usage or I/O error; 6 shard error (DIR_V1 not a valid v1 folder, OUT "
        "not empty)."
    ),
)
@click.argument("src", metavar="DIR_V1", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="The new version-2 folder (must not exist or be empty).")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary instead of the one line.")
@one_line_errors
def migrate(src: Path, out: Path, as_json: bool) -> None:
    from hdtf3d.shards.migrate import migrate_dir

    summary = migrate_dir(src, out)
    if as_json:
        emit_json(summary)
    else:
        click.echo(f"{out}: migrated {summary['clips']} clips, {summary['frames']} frames from {src} (valid)")


COMMANDS: list[click.Command] = [validate, migrate, card]

"""The ``hdtf3d`` command line: one module per command family, this file only assembles them."""

from __future__ import annotations

import click

from hdtf3d import __version__
from hdtf3d.cli import assets, dataset, track, train, validate, viz
from hdtf3d.errors import EXIT_CODES_HELP


@click.group(
    help=(
        "hdtf3d turns talking-head videos into per-frame FLAME-parameter shards (Parquet + 16 kHz wav).\n\n"
        "Typical use:  hdtf3d track video.mp4 -o shards/  then  hdtf3d validate shards/\n\n"
        + EXIT_CODES_HELP
    ),
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)
@click.version_option(__version__, prog_name="hdtf3d")
def main() -> None:
    pass


for _module in (track, dataset, validate, assets, train, viz):
    for _command in _module.COMMANDS:
        main.add_command(_command)

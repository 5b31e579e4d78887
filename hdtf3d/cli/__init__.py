"""The ``hdtf3d`` command line: one module per command family, this file only assembles them."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import click

from hdtf3d import __version__, interrupts
from hdtf3d.cli import assets, dataset, export, hdtf, track, train, validate, viz
from hdtf3d.cli.common import emit_json
from hdtf3d.errors import EXIT_CODES_HELP


class _Main(click.Group):
    """The top-level group: with ``--json`` anywhere on the command line, click's own usage errors (bad
    option, missing argument; exit 2) are a JSON object on stdout too, like every other error."""

    def main(  # type: ignore[override]
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        argv = list(sys.argv[1:] if args is None else args)
        if "--json" not in argv or not standalone_mode:
            try:
                return super().main(argv, prog_name, complete_var, standalone_mode, **extra)
            except SystemExit as exc:  # click's "Aborted!" (exit 1) for a signal before the command ran
                if exc.code == 1 and interrupts.received() is not None:
                    sys.exit(interrupts.exit_code())
                raise
        try:
            rv = super().main(argv, prog_name, complete_var, standalone_mode=False, **extra)
        except click.ClickException as exc:
            exc.show()
            emit_json({"ok": False, "error": exc.format_message(), "file": None, "kind": "usage",
                       "exit_code": exc.exit_code})  # fmt: skip
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("Aborted!", err=True)
            sys.exit(interrupts.exit_code() if interrupts.received() is not None else 1)
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(
    cls=_Main,
    help=(
        "hdtf3d turns talking-head videos into per-frame FLAME-parameter shards (Parquet + 16 kHz wav).\n\n"
        "Typical use:  hdtf3d track video.mp4 -o shards/  then  hdtf3d validate shards/\n\n"
        "Every command has --help (with the exit codes it can return); with --json its result, and any "
        "error, is one JSON object on stdout.\n\n" + EXIT_CODES_HELP
    ),
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)
@click.version_option(__version__, prog_name="hdtf3d")
def main() -> None:
    pass


for _module in (track, dataset, validate, assets, train, viz, hdtf, export):
    for _command in _module.COMMANDS:
        main.add_command(_command)

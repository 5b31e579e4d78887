"""The ``hdtf3d`` console script: Ctrl-C / SIGTERM are handled from the first instant (while the CLI's
modules import and click parses the options), then the command line runs (:mod:`hdtf3d.cli`)."""

from __future__ import annotations

import sys

from hdtf3d import interrupts


def run() -> None:
    """Entry point of the ``hdtf3d`` script and ``python -m hdtf3d``."""
    interrupts.install()  # a signal from here on: exit 130 / 143 and one line, never a traceback
    try:
        from hdtf3d.cli import main
    except KeyboardInterrupt as err:
        code = interrupts.exit_code(err)
        sys.stderr.write(f"hdtf3d: {'terminated (SIGTERM)' if code == 143 else 'interrupted'}\n")
        sys.exit(code)
    try:
        main(prog_name="hdtf3d")
    finally:  # the command is over (its files in place, its exit code set): a signal during Python's
        interrupts.ignore()  # shutdown must not kill the process by the default action (exit -2/-15)

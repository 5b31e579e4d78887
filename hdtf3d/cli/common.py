"""Shared CLI plumbing: map HDTF3DError to a one-line message and its exit code."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from hdtf3d.errors import EXIT_INTERRUPTED, EXIT_USAGE, HDTF3DError

F = TypeVar("F", bound=Callable[..., Any])


def one_line_errors(func: F) -> F:
    """Decorator: an HDTF3DError becomes ``hdtf3d: error: <file>: <reason>`` on stderr + its exit code;
    Ctrl-C exits 130."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except HDTF3DError as err:
            click.echo(f"hdtf3d: error: {err}", err=True)
            sys.exit(err.exit_code)
        except OSError as err:  # disk full, read-only folder, permissions: still one line, exit 2
            where = f"{err.filename}: " if err.filename else ""
            click.echo(f"hdtf3d: error: {where}{err.strerror or err}", err=True)
            sys.exit(EXIT_USAGE)
        except KeyboardInterrupt:  # click would turn it into "Aborted!" and exit 1 ("problems found")
            click.echo("hdtf3d: interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)

    return wrapper  # type: ignore[return-value]


def emit_json(obj: Any) -> None:
    """Print one JSON document on stdout (for --json)."""
    click.echo(json.dumps(obj, indent=2, sort_keys=True, default=str))


#: ``--assets DIR``: shared by every command that loads models
assets_option = click.option(
    "--assets",
    "assets_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Asset folder (with a manifest.json) searched first; then $HDTF3D_ASSETS, the user cache dir, "
    "the bundled demo assets.",
)

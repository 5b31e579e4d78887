"""Shared CLI plumbing and conventions.

- Errors: an HDTF3DError (or OSError) becomes one line ``hdtf3d: error: <file>: <reason>`` on stderr and
  its exit code; with ``--json`` the same error is also a JSON object on stdout
  (``{"ok": false, "error": reason, "file": file, "kind": ..., "exit_code": n}``), so scripts read one
  document either way.
- Help: every command's ``--help`` ends with the exit codes that command can return (:func:`exit_codes`).
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from hdtf3d import interrupts
from hdtf3d.errors import (
    EXIT_ASSET,
    EXIT_INTERRUPTED,
    EXIT_MEDIA,
    EXIT_NO_FACE,
    EXIT_OK,
    EXIT_PROBLEMS,
    EXIT_SHARD,
    EXIT_TERMINATED,
    EXIT_USAGE,
    HDTF3DError,
)

F = TypeVar("F", bound=Callable[..., Any])

#: the meaning of each exit code, as the help of a command lists it
EXIT_MEANINGS = {
    EXIT_OK: "ok",
    EXIT_PROBLEMS: "problems found",
    EXIT_USAGE: "usage or I/O error",
    EXIT_MEDIA: "media error (input cannot be decoded)",
    EXIT_NO_FACE: "no face",
    EXIT_ASSET: "asset error (missing, corrupt or wrong model file)",
    EXIT_SHARD: "shard error (cannot be written or read)",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C)",
    EXIT_TERMINATED: "terminated (SIGTERM)",
}


def exit_codes(*codes: int, **meanings: str) -> str:
    """The ``Exit codes: ...`` paragraph of a command's help: ``codes`` with their standard meaning,
    overridden per command by ``meanings`` keyed ``c<code>`` (e.g. ``c1="some clips failed"``)."""
    every = sorted({*codes, EXIT_INTERRUPTED, EXIT_TERMINATED})
    parts = [f"{c} {meanings.get(f'c{c}', EXIT_MEANINGS[c])}" for c in every]
    return "Exit codes: " + "; ".join(parts) + "."


def fail(file: str | None, reason: str, code: int, as_json: bool, kind: str = "error") -> None:
    """Report an error the CLI way (one line on stderr; with ``as_json`` also a JSON object on stdout)
    and exit with ``code``."""
    click.echo(f"hdtf3d: error: {file}: {reason}" if file else f"hdtf3d: error: {reason}", err=True)
    if as_json:
        emit_json({"ok": False, "error": reason, "file": file, "kind": kind, "exit_code": code})
    sys.exit(code)


def _interrupted(err: BaseException | None, as_json: bool) -> None:
    code = interrupts.exit_code(err)
    what = "terminated (SIGTERM)" if code == EXIT_TERMINATED else "interrupted"
    click.echo(f"hdtf3d: {what}", err=True)
    if as_json:
        emit_json({"ok": False, "error": what, "file": None, "kind": "interrupted", "exit_code": code})
    sys.exit(code)


def one_line_errors(func: F) -> F:
    """Decorator: an HDTF3DError becomes ``hdtf3d: error: <file>: <reason>`` on stderr + its exit code
    (with the command's ``--json``: also a JSON error object on stdout); Ctrl-C (SIGINT) exits 130 and
    SIGTERM 143, after the command's cleanup ran (:mod:`hdtf3d.interrupts`), with no traceback."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        as_json = bool(kwargs.get("as_json"))
        interrupts.install()
        try:
            result = func(*args, **kwargs)
            if interrupts.received() is not None:  # its exception was lost somewhere: still not a success
                _interrupted(None, as_json)
            return result
        except HDTF3DError as err:
            fail(err.path, err.reason, err.exit_code, as_json, type(err).__name__)
        except OSError as err:  # disk full, read-only folder, permissions: still one line, exit 2
            path = str(err.filename) if err.filename else None
            fail(path, str(err.strerror or err), EXIT_USAGE, as_json, "OSError")
        except KeyboardInterrupt as err:  # click would turn it into "Aborted!" and exit 1 ("problems found")
            _interrupted(err, as_json)
        finally:
            interrupts.uninstall()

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

"""The ``hdtf3d`` console script: Ctrl-C / SIGTERM are handled from the first instant (while the CLI's
modules import and click parses the options), then the command line runs (:mod:`hdtf3d.cli`)."""

from __future__ import annotations

import os
import sys

from hdtf3d import interrupts


def run() -> None:
    """Entry point of the ``hdtf3d`` script and ``python -m hdtf3d``."""
    interrupts.install()  # a signal from here on: exit 130 / 143 and one line, never a traceback
    try:
        from hdtf3d import code_cache

        code_cache.console_started()
        with code_cache.imports_without_gc():
            _cache_compiled_dataclasses()
            from hdtf3d.cli import main
    except KeyboardInterrupt as err:
        code = interrupts.exit_code(err)
        sys.stderr.write(f"hdtf3d: {'terminated (SIGTERM)' if code == 143 else 'interrupted'}\n")
        sys.exit(code)
    try:
        main(prog_name="hdtf3d")
    finally:  # the command is over (its files in place, its exit code set): a signal during Python's
        interrupts.ignore()  # shutdown must not kill the process by the default action (exit -2/-15)


def _cache_compiled_dataclasses() -> None:
    """The dataclasses' generated methods from the user cache dir (:mod:`hdtf3d.code_cache`), before the
    CLI's modules (and the command's, imported when it runs) define theirs; none when the user cache dir
    cannot be found or made (every class is then compiled as before)."""
    from hdtf3d import code_cache
    from hdtf3d.assets.registry import cache_root
    from hdtf3d.encoders.ort_cache import private_dir
    from hdtf3d.errors import HDTF3DError

    if os.environ.get("HDTF3D_NO_CODE_CACHE"):
        return
    try:  # no home directory (HOME unset, a uid without a passwd entry: Path.home() raises), an unusable
        folder = private_dir(cache_root(), "code")  # folder: the command runs without the cache
        code_cache.install(folder, sys.argv[1] if len(sys.argv) > 1 else "")
    except (RuntimeError, OSError, KeyError, HDTF3DError):
        pass

"""One exception type per failure kind, each carrying the file and the reason.

The CLI maps them to a one-line message ``<file>: <reason>`` and to the exit codes below.
"""

from __future__ import annotations

from pathlib import Path

EXIT_OK = 0
EXIT_PROBLEMS = 1  # `validate` found problems; `dataset` finished but some clips failed
EXIT_USAGE = 2  # bad options, unreadable paths (click uses 2 for usage errors too)
EXIT_MEDIA = 3  # the input video/audio cannot be decoded
EXIT_NO_FACE = 4  # no usable face in the clip
EXIT_ASSET = 5  # a model file is missing, corrupt or of the wrong format
EXIT_SHARD = 6  # a shard cannot be written or read
EXIT_INTERRUPTED = 130  # Ctrl-C (SIGINT), as shells report 128 + 2
EXIT_TERMINATED = 143  # SIGTERM (kill, a scheduler's stop), 128 + 15: handled like Ctrl-C

EXIT_CODES_HELP = (
    "Exit codes: 0 ok; 1 problems found (validate) or some clips failed (dataset); "
    "2 usage or I/O error; 3 media error; 4 no face; 5 asset error; 6 shard error; 130 interrupted "
    "(Ctrl-C); 143 terminated (SIGTERM). Interrupted runs leave no staging or temp files."
)


class HDTF3DError(Exception):
    """Base class: ``str(err)`` is the one-line message ``<file>: <reason>``."""

    exit_code = EXIT_USAGE

    def __init__(self, path: str | Path | None, reason: str) -> None:
        self.path = str(path) if path is not None else None
        self.reason = reason
        super().__init__(f"{self.path}: {reason}" if self.path else reason)


class MediaError(HDTF3DError):
    """A video or audio file cannot be opened or decoded."""

    exit_code = EXIT_MEDIA


class NoFaceError(HDTF3DError):
    """The clip has no usable face (or too few frames with one)."""

    exit_code = EXIT_NO_FACE


class AssetError(HDTF3DError):
    """A model/asset file is missing, corrupt, of the wrong format, or fails its checksum."""

    exit_code = EXIT_ASSET


class ShardError(HDTF3DError):
    """A shard or manifest cannot be written or read."""

    exit_code = EXIT_SHARD


class MissingDependencyError(HDTF3DError):
    """An optional dependency is not installed; the reason holds the exact pip line."""

    exit_code = EXIT_USAGE


def require(module: str, pip_name: str | None = None, extra: str | None = None):  # type: ignore[no-untyped-def]
    """Import an optional dependency or fail with the exact install line."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        line = f"pip install 'hdtf3d[{extra}]'" if extra else f"pip install {pip_name or module}"
        raise MissingDependencyError(None, f"optional dependency '{module}' is missing: {line}") from exc

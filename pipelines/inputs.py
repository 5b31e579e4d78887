"""Expand the ``INPUT...`` arguments of ``hdtf3d dataset`` into an ordered list of video files.

An input is one of:

- a video file (any extension except the list-file ones below; it need not be a valid video:
  undecodable files become failure-ledger rows later, not usage errors);
- a directory, scanned recursively for files whose extension is in :data:`VIDEO_EXTENSIONS`
  (hidden files and folders, names starting with ``.``, are skipped);
- a glob (``*``, ``?``, ``[...]``; ``**`` crosses folders), used when no file of that exact name exists;
- a text file listing paths (extension ``.txt``/``.lst``/``.list``): one input per line, relative to the
  list file's folder, ``#`` starts a comment, blank lines ignored; list entries may be globs or
  folders but not further list files.

Every input must yield at least one file; a missing path or an empty folder/glob is a
:class:`~hdtf3d.errors.HDTF3DError` (exit code 2). The result is de-duplicated by resolved path and
kept in the order the inputs were given (files inside one folder or glob sorted by path).
"""

from __future__ import annotations

import glob
from collections.abc import Iterable, Sequence
from pathlib import Path

from hdtf3d.errors import HDTF3DError

VIDEO_EXTENSIONS = frozenset({".mp4", ".mov", ".mkv", ".avi", ".webm", ".m4v", ".mpg", ".mpeg", ".flv"})
LIST_EXTENSIONS = frozenset({".txt", ".lst", ".list"})
_GLOB_CHARS = frozenset("*?[")


def is_video_name(path: Path) -> bool:
    """Whether a file name has one of the :data:`VIDEO_EXTENSIONS` (case-insensitive)."""
    return path.suffix.lower() in VIDEO_EXTENSIONS


def _scan_dir(folder: Path) -> list[Path]:
    """Video files under ``folder`` (recursive, hidden entries skipped), sorted by path."""
    found = []
    for path in folder.rglob("*"):
        rel = path.relative_to(folder)
        if any(part.startswith(".") for part in rel.parts):
            continue
        if path.is_file() and is_video_name(path):
            found.append(path)
    return sorted(found)


def _read_list_file(path: Path) -> list[str]:
    """Entries of a list file: BOM, CRLF, blank lines, ``#`` comments and surrounding spaces tolerated."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise HDTF3DError(path, f"cannot read list file: {exc}") from exc
    entries = []
    for line in text.splitlines():
        entry = line.split("#", 1)[0].strip()
        if entry:
            entries.append(entry)
    return entries


def _expand_one(entry: str, base: Path | None, allow_lists: bool) -> list[Path]:
    """Files named by one input; ``base`` is the folder relative entries are resolved against."""
    path = Path(entry).expanduser()
    if base is not None and not path.is_absolute():
        path = base / path
    if path.is_dir():
        videos = _scan_dir(path)
        if not videos:
            exts = " ".join(sorted(VIDEO_EXTENSIONS))
            raise HDTF3DError(path, f"folder holds no video files (extensions: {exts})")
        return videos
    if path.is_file():
        if path.suffix.lower() in LIST_EXTENSIONS:
            if not allow_lists:
                raise HDTF3DError(path, "list files may not name other list files")
            entries = _read_list_file(path)
            if not entries:
                raise HDTF3DError(path, "list file names no paths")
            out: list[Path] = []
            for sub in entries:
                out.extend(_expand_one(sub, path.parent, allow_lists=False))
            return out
        return [path]
    if _GLOB_CHARS & set(entry):
        matches = sorted(Path(m) for m in glob.glob(str(path), recursive=True))
        files: list[Path] = []
        for match in matches:
            if match.is_dir():
                files.extend(_scan_dir(match))
            elif match.is_file():
                files.append(match)
        if not files:
            raise HDTF3DError(entry, "glob matches no files")
        return files
    raise HDTF3DError(path, "no such file or folder")


def expand_inputs(inputs: Sequence[str | Path]) -> list[Path]:
    """Video paths named by ``inputs`` (files, folders, globs, list files), de-duplicated, in order.

    Raises :class:`~hdtf3d.errors.HDTF3DError` (exit code 2) for a missing path, a folder or glob
    without videos, an unreadable or empty list file, or no inputs at all.
    """
    if not inputs:
        raise HDTF3DError(None, "no INPUT given: pass video files, folders, globs or a list file")
    return _dedupe(p for entry in inputs for p in _expand_one(str(entry), None, allow_lists=True))


def _dedupe(paths: Iterable[Path]) -> list[Path]:
    """First occurrence of each resolved path, in order."""
    seen: set[Path] = set()
    out = []
    for path in paths:
        key = path.resolve()
        if key not in seen:
            seen.add(key)
            out.append(path)
    return out

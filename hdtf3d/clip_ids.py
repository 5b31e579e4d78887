"""Clip ids: checked before any work, so a bad name never costs a whole tracking run.

A clip id names the clip's files in a shard directory (``<clip_id>.parquet``, ``<clip_id>.wav``, a
``.incoming-<clip_id>`` staging folder, ``.<clip_id>.parquet.tmp-<pid>-<token>`` temp files). So it
must be one plain file-name component that ``hdtf3d validate`` does not treat as auxiliary:

* not empty, at most :data:`MAX_CLIP_ID_BYTES` bytes of UTF-8 (the longest derived name, a temp file,
  adds 30 bytes and must stay under the usual 255-byte file-name limit);
* no path separator (``/``, ``\\``), no control character, no leading/trailing space;
* not starting with ``_`` or ``.`` (``validate`` skips such names as auxiliary files), and not
  containing the temp-file marker ``.tmp-``;
* a plain name by the rule for every name read from a file (:func:`hdtf3d.safe_paths.name_problem`: no
  invisible or format characters, no dots-only name, nothing that Unicode normalisation turns into a
  separator or ``..``).
"""

from __future__ import annotations

import re
from pathlib import Path

from hdtf3d.errors import EXIT_USAGE, HDTF3DError
from hdtf3d.safe_paths import name_problem

MAX_CLIP_ID_BYTES = 200  #: longest clip id (UTF-8 bytes)
_PLAIN_ID = re.compile(r"[A-Za-z0-9+-][A-Za-z0-9_.+-]*")  #: ids that obviously pass every rule below
_TEMP_MARKER = ".tmp-"  # hdtf3d.shards.writer.TEMP_MARKER (not imported: no dependency on shards)


class ClipIdError(HDTF3DError):
    """A clip id that cannot name a clip's files (exit 2: fix the name or pass ``--clip-id``)."""

    exit_code = EXIT_USAGE


def clip_id_problem(clip_id: object) -> str | None:
    """Why ``clip_id`` (typed, or any value read from a file) is not a valid clip id, or None when it is."""
    if not isinstance(clip_id, str):
        return f"is not a string (a {type(clip_id).__name__})"
    if len(clip_id) <= MAX_CLIP_ID_BYTES and _PLAIN_ID.fullmatch(clip_id) and _TEMP_MARKER not in clip_id:
        return None  # the usual case (plain ASCII), decided at once: the same verdict as _rules
    return _rules(clip_id)


def _rules(clip_id: str) -> str | None:
    """:func:`clip_id_problem` without its fast path for plain ASCII ids."""
    if not clip_id:
        return "is empty"
    if clip_id != clip_id.strip():
        return "starts or ends with white space"
    if clip_id.startswith(("_", ".")):
        return "starts with '_' or '.' (names like that are auxiliary files that validate skips)"
    if "/" in clip_id or "\\" in clip_id:
        return "contains a path separator"
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in clip_id):
        return "contains a control character"
    if _TEMP_MARKER in clip_id:
        return f"contains {_TEMP_MARKER!r} (the marker of temp files)"
    try:
        size = len(clip_id.encode("utf-8"))
    except UnicodeEncodeError:
        return "is not valid UTF-8 (undecodable bytes in the file name)"
    if size > MAX_CLIP_ID_BYTES:
        return f"is {size} bytes long (at most {MAX_CLIP_ID_BYTES})"
    return name_problem(clip_id, single=True)  # the rule for every name read from a file


def check_clip_id(clip_id: str, source: str | Path | None = None, hint: str = "pass --clip-id") -> str:
    """Return ``clip_id`` or raise ClipIdError naming ``source`` (the video) and the reason."""
    problem = clip_id_problem(clip_id)
    if problem is not None:
        raise ClipIdError(source, f"clip id {clip_id[:60]!r} {problem}" + (f"; {hint}" if hint else ""))
    return clip_id

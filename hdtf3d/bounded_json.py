"""Bounded reading of untrusted JSON: a size limit, a nesting-depth limit checked *before* parsing, only
regular files, strict JSON (no NaN/Infinity), every breach one :class:`~hdtf3d.errors.HDTF3DError`.

Used for the files a folder from elsewhere brings: ``_manifest.json``, ``_journal.jsonl``,
``_failures.jsonl``, asset ``manifest.json`` files and the shards' footer JSON. A 100,000-deep array is
refused by a linear scan (no RecursionError), a FIFO is refused without a blocking read, a link to
``/dev/zero`` is refused without reading it (:func:`hdtf3d.safe_paths.read_regular`).

Limits (bytes): :data:`MAX_MANIFEST_BYTES` (about 50,000 clips), :data:`MAX_ASSET_MANIFEST_BYTES`,
:data:`MAX_FOOTER_BYTES`; depth :data:`MAX_DEPTH` (hdtf3d's own files nest at most 6 deep).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.errors import HDTF3DError, ShardError
from hdtf3d.safe_paths import read_regular

MAX_DEPTH = 64  #: deepest nesting of arrays/objects accepted
MAX_MANIFEST_BYTES = 64 << 20  #: _manifest.json, _journal.jsonl, _failures.jsonl
MAX_ASSET_MANIFEST_BYTES = 4 << 20  #: an asset folder's manifest.json
MAX_FOOTER_BYTES = 16 << 20  #: a shard's footer JSON (the ``hdtf3d`` key-value metadata)
_CHUNK = 1 << 22
_CODES = np.zeros(256, np.uint8)  # byte -> 1 quote, 2 opening bracket, 3 closing bracket
_CODES[0x22] = 1
_CODES[[0x5B, 0x7B]] = 2
_CODES[[0x5D, 0x7D]] = 3


def nesting_depth(data: bytes, limit: int = MAX_DEPTH) -> int:
    """Deepest nesting of ``[``/``{`` outside strings in the JSON text ``data`` (UTF-8), in linear time.

    Stops early and returns a value above ``limit`` as soon as the nesting exceeds it. Invalid JSON gives
    some number (the parser rejects the text afterwards).
    """
    if b"\\" in data:  # escaped backslashes, then escaped quotes: every '"' left delimits a string
        data = data.replace(b"\\\\", b"").replace(b'\\"', b"")
    raw = np.frombuffer(data, np.uint8)
    parity, depth, deepest = 0, 0, 0
    for start in range(0, raw.size, _CHUNK):
        codes = _CODES[raw[start : start + _CHUNK]]
        codes = codes[codes != 0]  # quotes and brackets only, in order
        if not codes.size:
            continue
        quote = codes == 1
        before = np.cumsum(quote, dtype=np.int64) - quote + parity  # quotes before each one
        outside = (before & 1) == 0
        steps = np.where(outside & (codes == 2), 1, 0) - np.where(outside & (codes == 3), 1, 0)
        levels = np.cumsum(steps, dtype=np.int64) + depth
        deepest = max(deepest, int(levels.max()))
        depth = int(levels[-1])
        parity = int(before[-1] + quote[-1]) & 1
        if deepest > limit:
            break
    return deepest


def _no_constants(name: str) -> Any:
    raise ValueError(f"{name} is not strict JSON")


def loads(
    data: bytes | str, where: str | Path, error: type[HDTF3DError] = ShardError, max_depth: int = MAX_DEPTH,
    what: str = "JSON",
) -> Any:  # fmt: skip
    """Parse strict UTF-8 JSON ``data`` whose nesting is at most ``max_depth``; ``error(where, <why>)``
    when it is not valid UTF-8, nests deeper, is not JSON or holds NaN/Infinity."""
    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(where, f"{what} is not UTF-8 text (byte {exc.start})") from exc
    depth = nesting_depth(raw, max_depth)
    if depth > max_depth:
        raise error(where, f"{what} nests deeper than {max_depth} levels: refusing to parse it")
    try:
        return json.loads(text, parse_constant=_no_constants)
    except RecursionError as exc:  # unreachable after the depth check; kept as a backstop
        raise error(where, f"{what} nests too deeply: refusing to parse it") from exc
    except ValueError as exc:
        raise error(where, f"{what} is not valid JSON: {exc}") from exc


def read_json(
    path: Path, max_bytes: int = MAX_MANIFEST_BYTES, error: type[HDTF3DError] = ShardError,
    max_depth: int = MAX_DEPTH, follow_symlinks: bool = False, what: str = "JSON",
) -> Any:  # fmt: skip
    """Parse the regular file ``path`` as bounded JSON (see :func:`loads` and
    :func:`hdtf3d.safe_paths.read_regular`); FileNotFoundError passes through."""
    return loads(read_regular(path, max_bytes, error, follow_symlinks), path, error, max_depth, what)


def read_json_lines(
    path: Path, max_bytes: int = MAX_MANIFEST_BYTES, error: type[HDTF3DError] = ShardError,
    max_depth: int = MAX_DEPTH,
) -> Iterator[tuple[int, Any | HDTF3DError]]:  # fmt: skip
    """``(line number, value)`` per non-blank line of the regular file ``path`` (JSON Lines); a line that
    is not bounded JSON gives ``(line number, error)`` instead, for the caller to skip or raise. The
    file-level checks (link, FIFO, size) raise; FileNotFoundError passes through."""
    data = read_regular(path, max_bytes, error)
    for number, line in enumerate(data.split(b"\n"), 1):
        if line.strip():
            try:
                yield number, loads(line, f"{path}:{number}", error, max_depth, "line")
            except HDTF3DError as exc:
                yield number, exc

"""The shard directory manifest ``_manifest.json``: one entry per clip with rows, duration, checksums, split.

Layout::

    {"schema_version": 1,
     "clips": {"<clip_id>": {"rows": int, "duration_s": float, "fps": float,
                             "parquet_sha256": hex, "wav_sha256": hex | null,
                             "split": "train" | "test" | null}},
     ...other top-level keys (kept as they are by updates)}

Updates are read-modify-write under an exclusive ``fcntl`` lock on ``.manifest.lock`` and land atomically.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hdtf3d.checksums import sha256_file  # re-exported
from hdtf3d.errors import ShardError
from hdtf3d.shards.reader import file_metadata, open_parquet
from hdtf3d.shards.writer import atomic_write_bytes

MANIFEST_NAME = "_manifest.json"
LOCK_NAME = ".manifest.lock"
MANIFEST_VERSION = 1
SPLITS = ("train", "test", None)
ENTRY_KEYS = ("rows", "duration_s", "fps", "parquet_sha256", "wav_sha256", "split")


def frames_duration(last_timestamp_s: float, fps: float) -> float:
    """Duration covered by the frames: presentation time of the last frame plus one frame period."""
    return float(last_timestamp_s) + 1.0 / float(fps)


def _check_manifest(doc: Any, path: Path) -> dict[str, Any]:
    if not isinstance(doc, dict) or not isinstance(doc.get("clips"), dict):
        raise ShardError(path, "manifest must be a JSON object with a 'clips' object")
    if doc.get("schema_version") != MANIFEST_VERSION:
        raise ShardError(path, f"unknown manifest schema_version {doc.get('schema_version')!r}")
    return doc


def load_manifest(directory: Path, missing_ok: bool = False) -> dict[str, Any]:
    """Parse ``directory/_manifest.json``.

    Args:
        directory: the shard directory.
        missing_ok: return an empty manifest instead of raising when the file does not exist.

    Raises:
        ShardError: missing (unless ``missing_ok``), not JSON, or not a version-1 manifest.
    """
    path = Path(directory) / MANIFEST_NAME
    if not path.exists():
        if missing_ok:
            return {"schema_version": MANIFEST_VERSION, "clips": {}}
        raise ShardError(path, "no manifest")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ShardError(path, f"unreadable manifest: {exc}") from exc
    return _check_manifest(doc, path)


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    fd = os.open(Path(directory) / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def dump_manifest(doc: dict[str, Any]) -> bytes:
    """Canonical manifest bytes (sorted keys, 2-space indent, trailing newline)."""
    return (json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def update_manifest(
    directory: Path,
    entries: dict[str, dict[str, Any] | None],
    top_level: dict[str, Any] | None = None,
) -> None:
    """Merge clip entries into the manifest (created when absent) atomically and under a lock.

    Args:
        directory: the shard directory.
        entries: ``{clip_id: entry}`` (see :func:`manifest_entry`); an entry of ``None`` removes the clip.
            Existing clips not named and unknown top-level keys are kept.
        top_level: extra top-level keys to set (e.g. ``{"split": {...}}``); ``clips`` and
            ``schema_version`` cannot be set this way.
    """
    reserved = {"clips", "schema_version"} & set(top_level or {})
    if reserved:
        raise ShardError(Path(directory) / MANIFEST_NAME, f"top-level keys {sorted(reserved)} are reserved")
    directory = Path(directory)
    for clip_id, entry in entries.items():
        if entry is not None:
            missing = [k for k in ENTRY_KEYS if k not in entry]
            if missing:
                raise ShardError(directory / MANIFEST_NAME, f"entry '{clip_id}' lacks {missing}")
            if entry["split"] not in SPLITS:
                raise ShardError(
                    directory / MANIFEST_NAME, f"entry '{clip_id}': bad split {entry['split']!r}"
                )
    with _locked(directory):
        doc = load_manifest(directory, missing_ok=True)
        for clip_id, entry in entries.items():
            if entry is None:
                doc["clips"].pop(clip_id, None)
            else:
                doc["clips"][clip_id] = dict(entry)
        doc.update(top_level or {})
        atomic_write_bytes(directory / MANIFEST_NAME, dump_manifest(doc))


_CLIP_INDEX = re.compile(r"(_\d+)+$")
_TAKE_PREFIX = re.compile(r"(^|_)(WDA|WRA)_")


def speaker_of(clip_id: str) -> str:
    """Default speaker key of a clip id (used by the split and the trainer's style codes).

    Trailing clip indices ``_<digits>`` are dropped (``RD_Radio34_000_0`` -> ``RD_Radio34``); for
    HDTF WDA/WRA names the take number is dropped too (``WDA_AmyKlobuchar1_000`` -> ``WDA_AmyKlobuchar``).
    The dataset run records each clip's speaker in its manifest entry; readers prefer that value.
    """
    base = _CLIP_INDEX.sub("", clip_id) or clip_id
    if _TAKE_PREFIX.search(base):
        base = base.rstrip("0123456789") or base
    return base


def manifest_entry(
    shard_path: Path, wav_path: Path | None, split: str | None, speaker: str | None = None
) -> dict[str, Any]:
    """Build a manifest entry from a written shard (and its wav).

    ``rows`` and ``fps`` come from the shard, ``duration_s`` is the last timestamp + 1/fps, checksums are
    SHA-256 of the files as they are on disk; ``speaker`` defaults to :func:`speaker_of` the file stem.
    """
    shard_path = Path(shard_path)
    if split not in SPLITS:
        raise ShardError(shard_path, f"bad split {split!r} (train, test or None)")
    pf = open_parquet(shard_path)
    meta = file_metadata(pf, shard_path)
    rows = pf.metadata.num_rows
    if rows == 0:
        raise ShardError(shard_path, "shard has no rows")
    fps = float(meta["fps"])
    last_group = pf.read_row_group(pf.num_row_groups - 1, columns=["timestamp_s"])
    last_ts = last_group.column("timestamp_s")[-1].as_py()
    if wav_path is not None and not Path(wav_path).is_file():
        raise ShardError(wav_path, "audio file does not exist")
    return {
        "rows": int(rows),
        "duration_s": round(frames_duration(last_ts, fps), 6),
        "fps": fps,
        "parquet_sha256": sha256_file(shard_path),
        "wav_sha256": sha256_file(Path(wav_path)) if wav_path is not None else None,
        "split": split,
        "speaker": speaker or speaker_of(shard_path.stem),
    }

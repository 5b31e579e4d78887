"""The dataset folder's manifest ``_manifest.json``: one entry per clip, what a tool needs to pick clips.

Version 2 (written now)::

    {"schema_version": 2,
     "clips": {"<clip_id>": {
         "rows": int, "duration_s": float, "fps": float, "width": int, "height": int,
         "parquet": "frames/<clip>.parquet", "parquet_sha256": hex,
         "wav": "audio/<clip>.wav" | null, "wav_sha256": hex | null,
         "split": "train" | "test" | null, "speaker": str,
         "demo_assets": bool, "assets": {asset_id: sha256}, "config_hash": str,
         "source": {"path": str, "sha256": hex | null},
         "track": {"residual_median_px": float | null, "residual_p95_px": float | null,
                   "face_ratio": float | null}}},
     ...other top-level keys (e.g. "split": the split's parameters; kept as they are by updates)}

Every value of an entry is derived from the shard's footer metadata (the complete record) and the files on
disk by :func:`clip_entry` / :func:`manifest_entry`; a value that was not measured is null. Version 1
(flat folders, read only) had only rows, duration_s, fps, the two checksums, split and speaker.
Schema 2.1 entries also repeat ``sync`` (the audio-video offset) and ``shot`` ({``of``: the tracked source
interval's id, ``index``: k, ``clips``: every clip published from it}: one source interval with cuts is
published as ``<of>_s<k>`` clips) when the footer has them.
``hdtf3d dataset`` adds ``parquet_bytes`` and ``wav_bytes`` (int | null): the sizes its worker published,
which a resumed run checks instead of re-reading every shard (``pipelines.dataset_resume``).

Updates are read-modify-write under an exclusive ``fcntl`` lock on ``.manifest.lock`` and land atomically.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hdtf3d.checksums import sha256_file  # re-exported
from hdtf3d.clip_ids import clip_id_problem
from hdtf3d.errors import ShardError
from hdtf3d.safe_paths import name_problem
from hdtf3d.shards.layout import MANIFEST_NAME, ShardLayout, layout_of_shard
from hdtf3d.shards.reader import file_metadata, open_parquet
from hdtf3d.shards.writer import atomic_write_bytes

LOCK_NAME = ".manifest.lock"
MANIFEST_VERSION = 2  # written now; version 1 manifests (flat folders) are read only
SPLITS = ("train", "test", None)
ENTRY_KEYS_V1 = ("rows", "duration_s", "fps", "parquet_sha256", "wav_sha256", "split")
#: keys of a version-2 entry that come from the shard footer (validate compares them with it)
FOOTER_KEYS = ("fps", "width", "height", "demo_assets", "assets", "config_hash", "source", "track")
#: entry keys derived from the footer only when the footer has them (schema 2.1; older shards lack them)
OPTIONAL_FOOTER_KEYS = ("sync", "shot")
ENTRY_KEYS = (*ENTRY_KEYS_V1, "speaker", "parquet", "wav", *FOOTER_KEYS[1:])


def entry_keys(version: int) -> tuple[str, ...]:
    """The keys every clip entry of a manifest of ``version`` has."""
    return ENTRY_KEYS_V1 if version == 1 else ENTRY_KEYS


def frames_duration(last_timestamp_s: float, fps: float) -> float:
    """Duration covered by the frames: presentation time of the last frame plus one frame period."""
    return float(last_timestamp_s) + 1.0 / float(fps)


def entry_problems(clip_id: str, entry: Any) -> list[tuple[str, str]]:
    """``(where, reason)`` for every way the entry ``clip_id`` of a manifest is unsafe to use: the key
    is not a valid clip id (:func:`hdtf3d.clip_ids.clip_id_problem`: one plain name, never ``../x`` or
    ``/x``), the entry is not an object, or its ``parquet``/``wav`` is not a plain relative name
    (:func:`hdtf3d.safe_paths.name_problem`). ``where`` is ``clips`` or ``<clip_id>.<key>``. Missing keys
    and paths that are safe but not the clip's own files are not unsafe (``hdtf3d validate`` reports
    them; readers find files through :class:`ShardLayout`, never through these values)."""
    problem = clip_id_problem(clip_id)
    if problem is not None:
        return [("clips", f"clip id {clip_id[:80]!r} {problem}")]
    if not isinstance(entry, dict):
        return [(clip_id, f"manifest entry is not an object (a JSON {type(entry).__name__})")]
    out = []
    for key in ("parquet", "wav"):
        if entry.get(key) is None:  # absent or null: names no file (validate reports what is missing)
            continue
        problem = name_problem(entry[key])
        if problem is not None:
            out.append((f"{clip_id}.{key}", f"path {str(entry[key])[:80]!r} {problem}"))
    return out


def parse_manifest(path: Path) -> dict[str, Any]:
    """The structure of the manifest file ``path``, read as untrusted input: a regular file (no symbolic
    link, FIFO or device) of at most :data:`hdtf3d.bounded_json.MAX_MANIFEST_BYTES`, bounded strict JSON,
    an object with a ``clips`` object and a known ``schema_version``. Entries are not checked (see
    :func:`entry_problems`); FileNotFoundError passes through."""
    from hdtf3d.bounded_json import read_json

    doc = read_json(path, what="manifest")
    if not isinstance(doc, dict) or not isinstance(doc.get("clips"), dict):
        raise ShardError(path, "manifest must be a JSON object with a 'clips' object")
    if doc.get("schema_version") not in (1, MANIFEST_VERSION):
        version = repr(doc.get("schema_version"))[:40]
        raise ShardError(path, f"unknown manifest schema_version {version}")
    return doc


def load_manifest(directory: Path, missing_ok: bool = False) -> dict[str, Any]:
    """Parse ``directory/_manifest.json`` and refuse it when any entry is unsafe to use.

    Args:
        directory: the shard directory.
        missing_ok: return an empty manifest instead of raising when the file does not exist.

    Raises:
        ShardError: missing (unless ``missing_ok``), not a regular file, too large or too deep, not JSON,
            not a version-1/2 manifest, or an entry :func:`entry_problems` finds unsafe
            (``<manifest>: <clip>.<key>: <reason>``).
    """
    path = Path(directory) / MANIFEST_NAME
    try:
        doc = parse_manifest(path)
    except FileNotFoundError:
        if missing_ok:
            return {"schema_version": MANIFEST_VERSION, "clips": {}}
        raise ShardError(path, "no manifest") from None
    for clip_id, entry in doc["clips"].items():
        problems = entry_problems(clip_id, entry)
        if problems:
            where, reason = problems[0]
            raise ShardError(path, f"{where}: {reason}")
    return doc


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    from hdtf3d.safe_paths import open_nofollow

    fd = open_nofollow(Path(directory) / LOCK_NAME, os.O_RDWR | os.O_CREAT)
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
        unsafe = entry_problems(clip_id, entry) if entry is not None else []
        if unsafe:
            raise ShardError(directory / MANIFEST_NAME, f"{unsafe[0][0]}: {unsafe[0][1]}")
        if entry is not None:
            missing = [k for k in entry_keys(MANIFEST_VERSION) if k not in entry]
            if missing:
                raise ShardError(directory / MANIFEST_NAME, f"entry '{clip_id}' lacks {missing}")
            if entry["split"] not in SPLITS:
                raise ShardError(
                    directory / MANIFEST_NAME, f"entry '{clip_id}': bad split {entry['split']!r}"
                )
    with _locked(directory):
        doc = load_manifest(directory, missing_ok=True)
        if doc["schema_version"] != MANIFEST_VERSION:
            raise ShardError(
                directory / MANIFEST_NAME, "a version-1 manifest is read only: convert with `hdtf3d migrate`"
            )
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


def _finite_or_none(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def footer_facts(meta: dict[str, Any]) -> dict[str, Any]:
    """The entry keys :data:`FOOTER_KEYS` (and those of :data:`OPTIONAL_FOOTER_KEYS` the footer has)
    derived from a shard's footer metadata (unmeasured: null)."""
    def block(key: str) -> dict[str, Any]:
        value = meta.get(key)
        return value if isinstance(value, dict) else {}

    source, assets, stats = block("source"), block("assets"), block("stats")
    optional: dict[str, Any] = {}
    offset = stats.get("av_offset")
    if isinstance(offset, dict):  # schema 2.1: the audio-video offset (hdtf3d.quality.av_offset)
        flagged = offset.get("flagged")
        optional["sync"] = {"av_offset_frames": _finite_or_none(offset.get("offset_frames")),
                            "av_offset_confidence": _finite_or_none(offset.get("confidence")),
                            "flagged": flagged if isinstance(flagged, bool) else None}
    shots = stats.get("shots")
    if isinstance(shots, dict):  # schema 2.1: the segment of its source interval (hdtf3d.quality.segments)
        optional["shot"] = {"of": shots.get("of"), "index": shots.get("index"), "clips": shots.get("clips")}
    return {
        "fps": meta.get("fps"),
        "width": meta.get("width"),
        "height": meta.get("height"),
        "demo_assets": meta.get("demo_assets"),
        "assets": {k: (v.get("sha256") if isinstance(v, dict) else None) for k, v in sorted(assets.items())},
        "config_hash": meta.get("config_hash"),
        "source": {"path": source.get("path"), "sha256": source.get("sha256")},
        "track": {
            "residual_median_px": _finite_or_none(stats.get("residual_median_px")),
            "residual_p95_px": _finite_or_none(stats.get("residual_p95_px")),
            "face_ratio": _finite_or_none(stats.get("face_found_ratio")),
        },
        **optional,
    }


def clip_entry(
    meta: dict[str, Any],
    *,
    rows: int,
    last_timestamp_s: float,
    parquet: str,
    parquet_sha256: str,
    wav: str | None,
    wav_sha256: str | None,
    split: str | None,
    speaker: str | None = None,
) -> dict[str, Any]:
    """One version-2 manifest entry from a shard's footer metadata and its files' facts (pure function).

    Args:
        meta: the shard's file-level ``hdtf3d`` metadata (the footer).
        rows: rows in the shard.
        last_timestamp_s: ``timestamp_s`` of the last row.
        parquet, wav: the files' paths relative to the dataset root (``frames/x.parquet``, ``audio/x.wav``).
        parquet_sha256, wav_sha256: SHA-256 of the files as on disk (wav: None when there is no audio).
        split: ``"train"``, ``"test"`` or None.
        speaker: default :func:`speaker_of` the clip id (of its source interval's id for a segment
            ``<clip>_s<k>``, so that all of a source's segments fall on one side of a speaker split).
    """
    if split not in SPLITS:
        raise ShardError(parquet, f"bad split {split!r} (train, test or None)")
    if rows <= 0:
        raise ShardError(parquet, "shard has no rows")
    facts = footer_facts(meta)
    fps = facts["fps"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
        raise ShardError(parquet, f"footer fps {fps!r} is not a positive number")
    clip_id = str(meta.get("clip_id") or Path(parquet).stem)
    shot = facts.get("shot") or {}
    of = shot.get("of")
    source_id = of if isinstance(of, str) and of else clip_id
    return {
        "rows": int(rows),
        "duration_s": round(frames_duration(last_timestamp_s, float(facts["fps"])), 6),
        **facts,
        "fps": float(facts["fps"]),
        "parquet": parquet,
        "parquet_sha256": parquet_sha256,
        "wav": wav,
        "wav_sha256": wav_sha256,
        "split": split,
        "speaker": speaker or speaker_of(source_id),  # the segments of one source: one speaker
    }


def manifest_entry(
    shard_path: Path, wav_path: Path | None, split: str | None, speaker: str | None = None
) -> dict[str, Any]:
    """Build the manifest entry of a written shard (and its wav) in a version-2 dataset folder.

    Reads the footer and the last timestamp, hashes the files as they are on disk and calls
    :func:`clip_entry`. Used by ``hdtf3d track``, the dataset run and ``hdtf3d migrate``.
    """
    shard_path = Path(shard_path)
    if split not in SPLITS:
        raise ShardError(shard_path, f"bad split {split!r} (train, test or None)")
    layout = layout_of_shard(shard_path)
    if layout.version != MANIFEST_VERSION:
        raise ShardError(shard_path, "not in a dataset folder's frames/ (version-1 folders are read only)")
    pf = open_parquet(shard_path)
    meta = file_metadata(pf, shard_path)
    rows = pf.metadata.num_rows
    if rows == 0:
        raise ShardError(shard_path, "shard has no rows")
    last_group = pf.read_row_group(pf.num_row_groups - 1, columns=["timestamp_s"])
    last_ts = last_group.column("timestamp_s")[-1].as_py()
    if wav_path is not None and not Path(wav_path).is_file():
        raise ShardError(wav_path, "audio file does not exist")
    return clip_entry(
        meta,
        rows=int(rows),
        last_timestamp_s=float(last_ts),
        parquet=layout.relative(shard_path),
        parquet_sha256=sha256_file(shard_path),
        wav=layout.relative(Path(wav_path)) if wav_path is not None else None,
        wav_sha256=sha256_file(Path(wav_path)) if wav_path is not None else None,
        split=split,
        speaker=speaker,
    )


__all__ = [
    "MANIFEST_NAME",
    "ShardLayout",
    "clip_entry",
    "entry_problems",
    "footer_facts",
    "load_manifest",
    "manifest_entry",
    "parse_manifest",
    "sha256_file",
    "speaker_of",
    "update_manifest",
]

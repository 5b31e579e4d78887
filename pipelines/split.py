"""Deterministic train/test split of the clips of a dataset run, recorded in ``_manifest.json``.

Four methods:

- ``none`` (default): every clip is ``train``.
- ``speaker`` (``--split-test K --seed S``): speakers are shuffled with ``random.Random(S)`` (from their
  sorted list) and taken into the test set while that keeps the test clip count <= K; if it is still
  short of K (or empty), the one remaining speaker that brings it closest to K is added. All clips of a
  speaker land on the same side, so the test count is K only approximately. Same clips + K + S -> same
  split.
- ``speaker_count`` (``--split-test-speakers K --seed S``): the sorted speakers shuffled with
  ``random.Random(S)``, the first K (with all their clips) in test: exactly K test speakers.
- ``file`` (``--split-file F``): lines ``<clip_id> train|test`` (``#`` comments, blank lines, BOM and CRLF
  tolerated) or a JSON document, either ``{"<clip_id>": "train"|"test", ...}`` or
  ``{"train": [ids...], "test": [ids...]}``. Every clip of the run must be listed; extra ids are ignored.

Speakers (the grouping key of both speaker splits and the trainer's style codes) come from
:func:`hdtf3d.shards.manifest.speaker_of` (HDTF naming) unless ``--speakers FILE`` gives them
(:func:`speakers_from_file`, CSV ``clip,speaker``).
"""

from __future__ import annotations

import hashlib
import random
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hdtf3d.errors import HDTF3DError

SPLITS = ("train", "test")


@dataclass(frozen=True)
class SplitResult:
    """The side of each clip plus the JSON description stored as the manifest's top-level ``split``."""

    assignment: dict[str, str]  #: clip id -> "train" | "test"
    info: dict[str, Any]  #: method, seed, counts, test speakers / file checksum


def _counts(assignment: Mapping[str, str]) -> dict[str, int]:
    return {f"{side}_clips": sum(1 for v in assignment.values() if v == side) for side in SPLITS}


def no_split(clip_ids: Iterable[str]) -> SplitResult:
    """Every clip in ``train``."""
    assignment = {c: "train" for c in sorted(clip_ids)}
    return SplitResult(assignment, {"method": "none", **_counts(assignment)})


def split_by_speaker(speakers: Mapping[str, str], test_clips: int, seed: int) -> SplitResult:
    """Seeded speaker-disjoint split with about ``test_clips`` test clips.

    ``speakers`` maps clip id -> speaker key. Raises HDTF3DError (exit 2) when ``test_clips`` < 1, when
    there are fewer than two speakers, or when the split would leave no training clip.
    """
    if test_clips < 1:
        raise HDTF3DError(None, f"--split-test must be >= 1, got {test_clips}")
    groups: dict[str, list[str]] = {}
    for clip_id in sorted(speakers):
        groups.setdefault(speakers[clip_id], []).append(clip_id)
    if len(groups) < 2:
        raise HDTF3DError(None, f"--split-test needs clips of at least 2 speakers, found {len(groups)}")
    order = sorted(groups)
    random.Random(seed).shuffle(order)
    chosen: list[str] = []
    count = 0
    for spk in order:
        if count + len(groups[spk]) <= test_clips:
            chosen.append(spk)
            count += len(groups[spk])
    rest = [s for s in order if s not in chosen]
    if count < test_clips and rest:
        best = min(rest, key=lambda s: abs(count + len(groups[s]) - test_clips))
        if count == 0 or abs(count + len(groups[best]) - test_clips) < test_clips - count:
            chosen.append(best)
            count += len(groups[best])
    if count >= len(speakers):
        raise HDTF3DError(None, f"--split-test {test_clips} would leave no training clip")
    test = set(chosen)
    assignment = {c: ("test" if speakers[c] in test else "train") for c in sorted(speakers)}
    info = {
        "method": "speaker",
        "seed": seed,
        "test_target": test_clips,
        "test_speakers": sorted(test),
        "speakers": len(groups),
        **_counts(assignment),
    }
    return SplitResult(assignment, info)


def _parse_split_text(path: Path, text: str) -> dict[str, str]:
    """``clip_id side`` lines -> mapping; malformed lines raise with ``file:line``."""
    table: dict[str, str] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) != 2 or fields[1] not in SPLITS:
            raise HDTF3DError(f"{path}:{lineno}", "want '<clip_id> train|test'")
        table[fields[0]] = fields[1]
    return table


def _parse_split_json(path: Path, text: str) -> dict[str, str]:
    """Either JSON form -> mapping."""
    from hdtf3d.bounded_json import loads

    doc = loads(text, path, HDTF3DError, what="split file")  # bounded depth: no RecursionError
    if not isinstance(doc, dict):
        raise HDTF3DError(path, "split JSON must be an object")
    if set(doc) <= set(SPLITS) and all(isinstance(v, list) for v in doc.values()):
        return {str(c): side for side, ids in doc.items() for c in ids}
    bad = [k for k, v in doc.items() if v not in SPLITS]
    if bad:
        raise HDTF3DError(path, f"clip {bad[0]!r}: side must be 'train' or 'test'")
    return {str(k): str(v) for k, v in doc.items()}


def split_from_file(path: Path, clip_ids: Iterable[str]) -> SplitResult:
    """Split read from ``path``; raises HDTF3DError (exit 2) if it is malformed or misses a clip."""
    from hdtf3d.bounded_json import MAX_MANIFEST_BYTES
    from hdtf3d.safe_paths import read_regular

    try:  # a regular file of bounded size (a FIFO or device is refused, never read)
        raw = read_regular(path, MAX_MANIFEST_BYTES, HDTF3DError, follow_symlinks=True)
    except OSError as exc:
        raise HDTF3DError(path, f"cannot read split file: {exc.strerror}") from exc
    text = raw.decode("utf-8-sig", errors="replace")
    parse = _parse_split_json if text.lstrip().startswith("{") else _parse_split_text
    table = parse(path, text)
    ids = sorted(clip_ids)
    absent = [c for c in ids if c not in table]
    if absent:
        shown = ", ".join(absent[:5]) + (" ..." if len(absent) > 5 else "")
        raise HDTF3DError(path, f"split file does not list {len(absent)} clip(s): {shown}")
    assignment = {c: table[c] for c in ids}
    info = {
        "method": "file",
        "file": path.name,
        "sha256": hashlib.sha256(raw).hexdigest(),
        "unused_entries": len(set(table) - set(ids)),
        **_counts(assignment),
    }
    return SplitResult(assignment, info)


def split_by_speaker_count(speakers: Mapping[str, str], test_speakers: int, seed: int) -> SplitResult:
    """Seeded speaker-disjoint split with exactly ``test_speakers`` speakers (all their clips) in test.

    ``speakers`` maps clip id -> speaker key; the sorted speaker list is shuffled with
    ``random.Random(seed)`` and the first K go to test. Raises HDTF3DError (exit 2) when K < 1 or when
    K would leave no training speaker.
    """
    groups = sorted(set(speakers.values()))
    if test_speakers < 1:
        raise HDTF3DError(None, f"--split-test-speakers must be >= 1, got {test_speakers}")
    if test_speakers >= len(groups):
        raise HDTF3DError(None, f"--split-test-speakers {test_speakers} leaves no training speaker "
                                f"({len(groups)} speakers)")
    order = list(groups)
    random.Random(seed).shuffle(order)
    test = set(order[:test_speakers])
    assignment = {c: ("test" if speakers[c] in test else "train") for c in sorted(speakers)}
    info = {"method": "speaker_count", "seed": seed, "test_speakers": sorted(test),
            "speakers": len(groups), **_counts(assignment)}
    return SplitResult(assignment, info)


def speakers_from_file(path: Path, clip_ids: Iterable[str]) -> dict[str, str]:
    """Clip id -> speaker from a CSV file of ``clip,speaker`` lines (an optional header line
    ``clip,speaker`` or ``clip_id,speaker``; ``#`` comments, blank lines, BOM and CRLF tolerated).

    Every clip of ``clip_ids`` must be listed (HDTF3DError, exit 2, names the first missing ones);
    extra rows are ignored, so one file can serve several runs.
    """
    try:
        text = path.read_bytes().decode("utf-8-sig", errors="replace")
    except OSError as exc:
        raise HDTF3DError(path, f"cannot read speakers file: {exc.strerror}") from exc
    table: dict[str, str] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        fields = [f.strip() for f in line.split("#", 1)[0].split(",")]
        if fields == [""]:
            continue
        if len(fields) != 2 or not all(fields):
            raise HDTF3DError(f"{path}:{lineno}", "want 'clip,speaker'")
        if fields[0] in ("clip", "clip_id") and fields[1] == "speaker" and not table:
            continue
        table[fields[0]] = fields[1]
    absent = [c for c in sorted(clip_ids) if c not in table]
    if absent:
        shown = ", ".join(absent[:5]) + (" ..." if len(absent) > 5 else "")
        raise HDTF3DError(path, f"speakers file does not list {len(absent)} clip(s): {shown}")
    return {c: table[c] for c in clip_ids}

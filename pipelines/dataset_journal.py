"""O(1) bookkeeping of a dataset run: an append-only journal, folded into the manifest and the ledger.

While a run goes, the parent appends one line per finished clip to ``DIR/_journal.jsonl``::

    {"clip": "<id>", "ok": true, "entry": {...manifest entry...}}
    {"clip": "<id>", "ok": false, "row": {...failure row...}}
    {"clip": "<id>", "ok": false, "removed": true}   (its job now publishes other shot clips)

(one ``write`` of a few hundred bytes on an ``O_APPEND`` descriptor: constant cost per clip, whatever the
size of the dataset). :func:`consolidate` folds the journal into ``_manifest.json`` and
``_failures.jsonl`` (one rewrite of each) and then deletes it; a run calls it at its start (a killed run's
journal is replayed; replaying twice gives the same result) and at its end. A line cut by ``kill -9`` is
ignored: its clip is then checked like any other at the next start. The journal is read as untrusted
input (a dataset folder may come from elsewhere): never through a symbolic link, bounded in size and
depth, and a finished clip's record naming an unsafe clip id or path stops the run (ShardError, exit 6).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from hdtf3d.bounded_json import read_json_lines
from hdtf3d.errors import HDTF3DError, ShardError
from hdtf3d.safe_paths import open_nofollow
from hdtf3d.shards.manifest import entry_problems, load_manifest, update_manifest
from pipelines.dataset_shots import source_of
from pipelines.split import SplitResult

JOURNAL_NAME = "_journal.jsonl"
FAILURES_NAME = "_failures.jsonl"


class Journal:
    """Appends completion records to ``DIR/_journal.jsonl`` (the run's parent process only)."""

    def __init__(self, out_dir: Path) -> None:
        self.path = Path(out_dir) / JOURNAL_NAME
        self.fd = open_nofollow(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)  # a link: refused

    def _append(self, record: dict[str, Any]) -> None:
        line = (json.dumps(record, sort_keys=True, allow_nan=False) + "\n").encode()
        os.write(self.fd, line)  # one write on O_APPEND: whole lines, even with a kill -9 around it

    def ok(self, clip_id: str, entry: dict[str, Any]) -> None:
        """``clip_id`` is in the directory with manifest entry ``entry``."""
        self._append({"clip": clip_id, "ok": True, "entry": entry})

    def removed(self, clip_id: str) -> None:
        """``clip_id`` left the directory without failing (its job now publishes other shot clips)."""
        self._append({"clip": clip_id, "ok": False, "removed": True})

    def failed(self, clip_id: str, row: dict[str, Any]) -> None:
        """``clip_id`` failed (``row`` is its ledger row); its old shard, if any, is already removed."""
        self._append({"clip": clip_id, "ok": False, "row": row})

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _lines(path: Path) -> list[tuple[int, Any]]:
    """``(line number, value)`` of the JSON lines of ``path`` (bounded; no link, FIFO or device: those
    raise ShardError); lines that are not bounded JSON (a line cut by ``kill -9``) are dropped."""
    try:
        return [(n, v) for n, v in read_json_lines(path) if not isinstance(v, HDTF3DError)]
    except FileNotFoundError:
        return []


def _check_record(path: Path, number: int, rec: dict[str, Any]) -> None:
    """ShardError ``<journal>:<line>: <reason>`` when a finished clip's id or entry is unsafe to use.
    (A failure record names no file: its clip id may be the invalid name that made the clip fail.)"""
    if rec["ok"]:
        unsafe = entry_problems(rec["clip"], rec["entry"])
        if unsafe:
            raise ShardError(f"{path}:{number}", f"{unsafe[0][0]}: {unsafe[0][1]}")


def read_journal(out_dir: Path) -> list[dict[str, Any]]:
    """The journal's complete records in order (missing file: none; lines that are not JSON or not
    records are dropped). ShardError when it is a symbolic link (never replayed), not a regular file, too
    large, or a record names an unsafe clip id or path."""
    path = Path(out_dir) / JOURNAL_NAME
    records = []
    for number, rec in _lines(path):
        if not isinstance(rec, dict) or not isinstance(rec.get("clip"), str):
            continue
        ok_entry = rec.get("ok") is True and isinstance(rec.get("entry"), dict)
        gone = rec.get("ok") is False and (isinstance(rec.get("row"), dict) or rec.get("removed") is True)
        if ok_entry or gone:
            _check_record(path, number, rec)
            records.append(rec)
    return records


def load_failures(out_dir: Path) -> dict[str, dict[str, Any]]:
    """Rows of ``_failures.jsonl`` by clip (missing file: empty; unparsable lines are dropped); read like
    the journal (ShardError for a link, a special file, a file beyond the bounds). A row's clip id names
    no file (it may be the invalid name the clip failed for)."""
    rows: dict[str, dict[str, Any]] = {}
    for _number, row in _lines(Path(out_dir) / FAILURES_NAME):
        if isinstance(row, dict) and isinstance(row.get("clip"), str):
            rows[row["clip"]] = row
    return rows


def write_failures(out_dir: Path, rows: dict[str, dict[str, Any]]) -> None:
    """Rewrite ``_failures.jsonl`` atomically (sorted by clip; removed when empty)."""
    from hdtf3d.shards.writer import atomic_write_bytes

    path = Path(out_dir) / FAILURES_NAME
    if not rows:
        path.unlink(missing_ok=True)
        return
    text = "".join(json.dumps(rows[c], sort_keys=True) + "\n" for c in sorted(rows))
    atomic_write_bytes(path, text.encode())


def counted_split(info: dict[str, Any], clips: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The split description with its counts taken from the clips in the directory (failed clips have
    no entry, so they are never counted; ``added_to_train`` keeps only clips that now have a shard)."""
    sides = [e.get("split") for e in clips.values()]
    out = {**info, "train_clips": sides.count("train"), "test_clips": sides.count("test")}
    added = [c for c in info.get("added_to_train", []) if c in clips]
    out.pop("added_to_train", None)
    if added:
        out["added_to_train"] = added
    return out


def consolidate(out_dir: Path, split: SplitResult) -> dict[str, Any]:
    """Fold the journal into the manifest and the ledger, set every entry's side from ``split``, store the
    split description, delete the journal. Returns ``{"clips": ..., "split": ..., "failures": ...}``."""
    doc = load_manifest(out_dir, missing_ok=True)
    clips: dict[str, dict[str, Any]] = doc["clips"]
    failures = load_failures(out_dir)
    changed: dict[str, dict[str, Any] | None] = {}
    for rec in read_journal(out_dir):
        clip = rec["clip"]
        if rec["ok"]:
            clips[clip] = changed[clip] = rec["entry"]
            failures.pop(clip, None)
            failures.pop(source_of(clip, rec["entry"]), None)  # a job published as shots: done now
        else:
            if clips.pop(clip, None) is not None:
                changed[clip] = None
            if not rec.get("removed"):
                failures[clip] = rec["row"]
    for clip, entry in sorted(clips.items()):  # a shot clip is on its job's side
        side = split.assignment.get(clip, split.assignment.get(source_of(clip, entry)))
        if side is not None and entry.get("split") != side:
            clips[clip] = changed[clip] = {**entry, "split": side}
    info = counted_split(split.info, clips)
    if changed or doc.get("split") != info:
        update_manifest(out_dir, changed, top_level={"split": info})
    write_failures(out_dir, failures)
    (Path(out_dir) / JOURNAL_NAME).unlink(missing_ok=True)
    return {"clips": clips, "split": info, "failures": failures}

"""O(1) bookkeeping of a dataset run: an append-only journal, folded into the manifest and the ledger.

While a run goes, the parent appends one line per finished clip to ``DIR/_journal.jsonl``::

    {"clip": "<id>", "ok": true, "entry": {...manifest entry...}}
    {"clip": "<id>", "ok": false, "row": {...failure row...}}

(one ``write`` of a few hundred bytes on an ``O_APPEND`` descriptor: constant cost per clip, whatever the
size of the dataset). :func:`consolidate` folds the journal into ``_manifest.json`` and
``_failures.jsonl`` (one rewrite of each) and then deletes it; a run calls it at its start (a killed run's
journal is replayed; replaying twice gives the same result) and at its end. A line cut by ``kill -9`` is
ignored: its clip is then checked like any other at the next start.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from hdtf3d.shards.manifest import load_manifest, update_manifest
from pipelines.split import SplitResult

JOURNAL_NAME = "_journal.jsonl"
FAILURES_NAME = "_failures.jsonl"


class Journal:
    """Appends completion records to ``DIR/_journal.jsonl`` (the run's parent process only)."""

    def __init__(self, out_dir: Path) -> None:
        self.path = Path(out_dir) / JOURNAL_NAME
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def _append(self, record: dict[str, Any]) -> None:
        line = (json.dumps(record, sort_keys=True, allow_nan=False) + "\n").encode()
        os.write(self.fd, line)  # one write on O_APPEND: whole lines, even with a kill -9 around it

    def ok(self, clip_id: str, entry: dict[str, Any]) -> None:
        """``clip_id`` is in the directory with manifest entry ``entry``."""
        self._append({"clip": clip_id, "ok": True, "entry": entry})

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


def read_journal(out_dir: Path) -> list[dict[str, Any]]:
    """The journal's complete records in order (missing file: none; unparsable lines are dropped)."""
    path = Path(out_dir) / JOURNAL_NAME
    if not path.is_file():
        return []
    records = []
    for line in path.read_bytes().decode("utf-8", errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        ok_entry = rec.get("ok") is True and isinstance(rec.get("entry"), dict)
        if isinstance(rec, dict) and isinstance(rec.get("clip"), str) and (
            ok_entry or (rec.get("ok") is False and isinstance(rec.get("row"), dict))
        ):
            records.append(rec)
    return records


def load_failures(out_dir: Path) -> dict[str, dict[str, Any]]:
    """Rows of ``_failures.jsonl`` by clip (missing file: empty; unparsable lines are dropped)."""
    path = Path(out_dir) / FAILURES_NAME
    rows: dict[str, dict[str, Any]] = {}
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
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
        else:
            if clips.pop(clip, None) is not None:
                changed[clip] = None
            failures[clip] = rec["row"]
    for clip, side in split.assignment.items():
        entry = clips.get(clip)
        if entry is not None and entry.get("split") != side:
            clips[clip] = changed[clip] = {**entry, "split": side}
    info = counted_split(split.info, clips)
    if changed or doc.get("split") != info:
        update_manifest(out_dir, changed, top_level={"split": info})
    write_failures(out_dir, failures)
    (Path(out_dir) / JOURNAL_NAME).unlink(missing_ok=True)
    return {"clips": clips, "split": info, "failures": failures}

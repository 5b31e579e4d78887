"""Progress bar and end-of-run summary of ``hdtf3d dataset`` (JSON for ``--json``, a table for people)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pipelines.dataset_plan import DatasetPlan


class Summary:
    """Counts clips/frames as they finish, drives a tqdm bar (clips, frames/s over all workers, ETA)."""

    def __init__(self, total: int, plan: DatasetPlan, split: dict[str, Any], config_hash: str,
                 workers: int, backend: str) -> None:
        self.total = total
        self.plan = plan
        self.split = split
        self.config_hash = config_hash
        self.workers = workers
        self.backend = backend
        self.ok = self.failed = self.skipped = 0
        self.frames = 0  #: frames tracked in this run
        self.video_s = 0.0  #: seconds of video tracked in this run
        self.dataset_frames = 0  #: frames of every clip of the plan now in the directory (ok + skipped)
        self.dataset_video_s = 0.0
        self.failures: list[dict[str, Any]] = []
        self.truncated: dict[str, str] = {}
        self.av_offset_flagged: dict[str, float | None] = {}  #: clip -> offset beyond --max-av-offset
        self.t0 = time.perf_counter()
        self.wall_s = 0.0
        self._bar: Any = None

    def start(self, todo: int, progress: bool) -> None:
        """Open the progress over the ``todo`` clips that need tracking (a bar on a terminal, a plain
        line every few seconds in a log: clips, frames, frames/s over all workers, ETA)."""
        from hdtf3d.progress import Progress

        self.t0 = time.perf_counter()
        self._bar = Progress(todo, "dataset", unit="clip", enabled=progress and todo > 0)

    def _tick(self, frames: int = 0) -> None:
        if self._bar is not None:
            self._bar.update(1, frames=frames)

    def add_skipped(self, entry: dict[str, Any]) -> None:
        """A clip whose shard was already current (``entry`` is its manifest entry)."""
        self.skipped += 1
        self.dataset_frames += int(entry["rows"])
        self.dataset_video_s += float(entry["duration_s"])

    def add_ok(self, outcome: dict[str, Any], entry: dict[str, Any]) -> None:
        """A clip tracked in this run."""
        self.ok += 1
        self.frames += int(outcome["frames"])
        self.video_s += float(entry["duration_s"])
        self.dataset_frames += int(entry["rows"])
        self.dataset_video_s += float(entry["duration_s"])
        if outcome.get("truncated"):
            self.truncated[outcome["clip"]] = outcome["truncated"]
        sync = entry.get("sync")
        if isinstance(sync, dict) and sync.get("flagged"):  # --max-av-offset with --av-offset-action flag
            self.av_offset_flagged[outcome["clip"]] = sync.get("av_offset_frames")
        self._tick(int(outcome["frames"]))

    def add_failed(self, row: dict[str, Any]) -> None:
        """A clip that failed (``row`` is its ledger row)."""
        self.failed += 1
        self.failures.append(row)
        self._tick()

    def finish(self) -> None:
        """Stop the clock and close the bar."""
        self.wall_s = time.perf_counter() - self.t0
        if self._bar is not None:
            self._bar.close()

    def to_json(self) -> dict[str, Any]:
        """Machine-readable summary (what ``--json`` prints)."""
        return {
            "clips": {"total": self.total, "ok": self.ok, "failed": self.failed, "skipped": self.skipped},
            "frames": self.frames,
            "video_hours": self.video_s / 3600.0,
            "dataset_frames": self.dataset_frames,
            "dataset_video_hours": self.dataset_video_s / 3600.0,
            "wall_s": self.wall_s,
            "fps": self.frames / self.wall_s if self.wall_s > 0 else 0.0,
            "workers": self.workers,
            "backend": self.backend,
            "config_hash": self.config_hash,
            "split": self.split,
            "failures": sorted(self.failures, key=lambda r: r["clip"]),
            "truncated": self.truncated,
            "av_offset_flagged": dict(sorted(self.av_offset_flagged.items())),
            "missing_videos": self.plan.missing_videos,
            "unannotated": self.plan.unannotated,
            "annotation_problems": self.plan.annotation_problems,
        }


def format_summary(doc: dict[str, Any]) -> str:
    """The human summary table (plus failure and missing-video lists) of a :meth:`Summary.to_json` doc."""
    clips = doc["clips"]
    rows = [
        ("clips ok", str(clips["ok"])),
        ("clips failed", str(clips["failed"])),
        ("clips skipped (already done)", str(clips["skipped"])),
        ("clips total", str(clips["total"])),
        ("frames tracked", str(doc["frames"])),
        ("video tracked", f"{doc['video_hours']:.3f} h"),
        ("dataset now", f"{doc['dataset_frames']} frames, {doc['dataset_video_hours']:.3f} h"),
        ("wall time", f"{doc['wall_s']:.1f} s"),
        ("throughput", f"{doc['fps']:.1f} frames/s ({doc['workers']} {doc['backend']} workers)"),
        ("split", f"{doc['split']['method']}: {doc['split']['train_clips']} train / "
                  f"{doc['split']['test_clips']} test"),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    for row in doc["failures"]:
        tries = f" after {row['attempts']} attempts" if row.get("attempts", 1) > 1 else ""
        lines.append(f"FAILED {row['clip']} [{row['stage'] or '?'}] {row['error']}{tries}: {row['message']}")
    for clip, why in sorted(doc["truncated"].items()):
        lines.append(f"TRUNCATED {clip}: {why}")
    for clip, frames in doc.get("av_offset_flagged", {}).items():
        lines.append(f"AV OFFSET {clip}: {frames:+.2f} frames, beyond --max-av-offset (kept, flagged)")
    if doc["missing_videos"]:
        lines.append(f"missing videos ({len(doc['missing_videos'])}): {', '.join(doc['missing_videos'])}")
    if doc["unannotated"]:
        names = ", ".join(doc["unannotated"])
        lines.append(f"not annotated, not processed ({len(doc['unannotated'])}): {names}")
    for problem in doc["annotation_problems"]:
        lines.append(f"annotation: {problem}")
    return "\n".join(lines)

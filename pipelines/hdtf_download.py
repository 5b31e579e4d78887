"""`hdtf3d hdtf download`: the source videos of HDTF's lists into RAW_DIR, resumably, with a ledger.

Plan: every video of ``<xx>_annotion_time.txt`` (parsed by :mod:`pipelines.hdtf`) with its URL
(``xx_video_url.txt``) and height (``xx_resolution.txt``). A video is saved as ``RAW/<xx>_<name>.mp4``,
the name the HDTF matcher looks for first, so ``hdtf3d dataset RAW --hdtf-annotations ANN`` follows.

Resume and atomicity: yt-dlp works in ``RAW/.hdtf3d-download/`` (hidden: the dataset's input scan skips
it) and resumes its ``.part`` files there. A finished download is probed (:func:`probe_complete`: the
header opens, and frames decode at the end of the file and at the last annotated second) before it is
moved to its final name, so a file under a final name is complete. On the next run a file under its
final name is probed again and skipped when complete (no network); one that fails the probe (e.g. a
truncated copy from another tool) is moved to the staging folder and fetched again.

Ledger ``RAW/_download_ledger.jsonl``: one JSON row per video that could not be had in the last run
(key, subset, name, url, reason, message, attempts); rewritten atomically after each run, so a video
obtained later drops out. An interrupted run (Ctrl-C: transfers stop at their next progress report,
their ``.part`` files stay resumable) leaves ledger and summary as the last finished run wrote them.
``RAW/_download_summary.json``: the summary (also printed).
"""

from __future__ import annotations

import json
import os
import shutil
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from hdtf3d.errors import HDTF3DError, MediaError
from pipelines.hdtf import SUBSETS, HdtfAnnotations, parse_annotations
from pipelines.hdtf_fetch import FetchConfig, fetch_video

STAGING_DIR = ".hdtf3d-download"
LEDGER_NAME = "_download_ledger.jsonl"
SUMMARY_NAME = "_download_summary.json"


@dataclass(frozen=True)
class PlannedVideo:
    """One source video to fetch: ``key`` = ``<subset>_<name>``; ``clips`` annotated intervals of
    ``annotated_s`` seconds in all, the last ending at ``last_end_s``; ``height`` from the lists (None:
    not given or 0)."""

    key: str
    subset: str
    name: str
    url: str | None
    height: int | None
    clips: int
    annotated_s: float
    last_end_s: float


@dataclass
class VideoOutcome:
    """The result of one video: status "ok" (fetched now), "present" (complete from an earlier run),
    "failed" or "planned" (dry run); ``height`` and ``duration_s`` are measured on the file."""

    video: PlannedVideo
    status: str
    reason: str | None = None
    message: str | None = None
    attempts: int = 0
    height: int | None = None
    duration_s: float | None = None
    size_bytes: int | None = None
    replaced_incomplete: bool = False


def plan_download(annotations: HdtfAnnotations) -> list[PlannedVideo]:
    """The videos of the annotations, in file order (subset RD, WDA, WRA)."""
    out = []
    for v in annotations.videos.values():
        out.append(PlannedVideo(
            key=v.key, subset=v.subset, name=v.name, url=v.url, height=v.resolution or None,
            clips=len(v.intervals), annotated_s=sum(e - s for s, e in v.intervals),
            last_end_s=max(e for _, e in v.intervals)))  # fmt: skip
    return out


def probe_complete(path: Path, need_end_s: float) -> tuple[str | None, int | None, float | None]:
    """(problem or None, height, duration_s) of a downloaded file.

    Complete means: the header opens and frames decode in the last second of the stream and in the
    second before ``need_end_s`` (a truncated mp4 keeps its full-length header, so the header alone
    proves nothing). A stream shorter than the annotations (by more than 0.5 s) is a problem too.
    """
    from hdtf3d.media.decode import iter_frame_batches, probe_video

    try:
        info = probe_video(path)
    except MediaError as exc:
        return f"does not open as a video: {exc.reason}", None, None
    if info.duration_s < need_end_s - 0.5:
        return (f"{info.duration_s:.1f} s long, the annotations need {need_end_s:.1f} s",
                info.height, info.duration_s)  # fmt: skip
    for end in sorted({info.duration_s, min(need_end_s, info.duration_s)}):
        start, frames = max(0.0, end - 1.0), 0
        try:  # every frame of the window: the decoder raises where the data stops
            for batch in iter_frame_batches(path, 8, start, end):
                frames += len(batch)
        except MediaError as exc:
            return f"truncated: decoding {start:.1f}-{end:.1f} s fails ({exc.reason})", info.height, None
        if frames == 0:
            return f"truncated: no frame decodes at {start:.1f}-{end:.1f} s", info.height, None
    return None, info.height, info.duration_s


def _final_path(raw_dir: Path, video: PlannedVideo) -> Path:
    return raw_dir / f"{video.key}.mp4"


def fetch_one(video: PlannedVideo, raw_dir: Path, config: FetchConfig,
              stop: threading.Event | None = None) -> VideoOutcome:
    """Skip a complete file, else fetch, probe and move into place (the module docstring's rules)."""
    final, staging = _final_path(raw_dir, video), raw_dir / STAGING_DIR
    replaced = False
    if final.is_file():
        problem, height, duration = probe_complete(final, video.last_end_s)
        if problem is None:
            return VideoOutcome(video, "present", height=height, duration_s=duration,
                                size_bytes=final.stat().st_size)  # fmt: skip
        staging.mkdir(parents=True, exist_ok=True)
        os.replace(final, staging / f"{video.key}.incomplete.mp4")
        replaced = True
    if not video.url:
        return VideoOutcome(video, "failed", "no_url", f"no URL in {video.subset}_video_url.txt",
                            replaced_incomplete=replaced)  # fmt: skip
    measured: dict[str, Any] = {}

    def verify(path: Path) -> str | None:
        problem, measured["height"], measured["duration"] = probe_complete(path, video.last_end_s)
        return problem

    res = fetch_video(video.url, staging / video.key, video.key, video.height, config, verify, stop)
    if res.path is None:
        return VideoOutcome(video, "failed", res.reason, res.message, res.attempts,
                            replaced_incomplete=replaced)
    os.replace(res.path, final)
    shutil.rmtree(staging / video.key, ignore_errors=True)
    (staging / f"{video.key}.incomplete.mp4").unlink(missing_ok=True)
    return VideoOutcome(video, "ok", attempts=res.attempts, height=measured.get("height"),
                        duration_s=measured.get("duration"), size_bytes=final.stat().st_size,
                        replaced_incomplete=replaced)  # fmt: skip


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def ledger_rows(outcomes: list[VideoOutcome]) -> list[dict[str, Any]]:
    """One row per failed video, in plan order."""
    return [{"key": o.video.key, "subset": o.video.subset, "name": o.video.name, "url": o.video.url,
             "reason": o.reason, "message": o.message, "attempts": o.attempts}
            for o in outcomes if o.status == "failed"]  # fmt: skip


def summarize(outcomes: list[VideoOutcome], dry_run: bool) -> dict[str, Any]:
    """Per subset and in total: videos, clips and hours annotated, obtained, failed; reasons; bytes.

    Hours obtained are the annotated seconds of the videos obtained (their files cover the annotations:
    :func:`probe_complete`)."""
    def block(items: list[VideoOutcome]) -> dict[str, Any]:
        got = [o for o in items if o.status in ("ok", "present")]
        reasons: dict[str, int] = {}
        for o in items:
            if o.status == "failed":
                reasons[str(o.reason)] = reasons.get(str(o.reason), 0) + 1
        heights = [o for o in got if o.video.height and o.height is not None]
        return {
            "videos": len(items), "with_url": sum(o.video.url is not None for o in items),
            "clips": sum(o.video.clips for o in items),
            "seconds": round(sum(o.video.annotated_s for o in items), 2),
            "hours": round(sum(o.video.annotated_s for o in items) / 3600.0, 3),
            "obtained": None if dry_run else {
                "videos": len(got), "fetched_now": sum(o.status == "ok" for o in got),
                "already_present": sum(o.status == "present" for o in got),
                "clips": sum(o.video.clips for o in got),
                "seconds": round(sum(o.video.annotated_s for o in got), 2),
                "hours": round(sum(o.video.annotated_s for o in got) / 3600.0, 3),
                "bytes": sum(o.size_bytes or 0 for o in got),
                "height_as_annotated": sum(o.height == o.video.height for o in heights),
                "height_differs": sum(o.height != o.video.height for o in heights)},
            "failed": None if dry_run else {"videos": sum(o.status == "failed" for o in items),
                                            "by_reason": dict(sorted(reasons.items()))},
        }  # fmt: skip

    subsets = {s: block([o for o in outcomes if o.video.subset == s]) for s in SUBSETS}
    return {"dry_run": dry_run, "subsets": {s: b for s, b in subsets.items() if b["videos"]},
            "total": block(outcomes)}  # fmt: skip


def run_download(
    annotations_dir: Path,
    raw_dir: Path,
    config: FetchConfig,
    jobs: int = 1,
    dry_run: bool = False,
    on_done: Callable[[int, int, VideoOutcome], None] | None = None,
) -> dict[str, Any]:
    """Fetch every planned video (``jobs`` at a time), write the ledger and summary, return the summary.

    ``dry_run`` touches neither the network nor RAW_DIR: every video is "planned". ``on_done(i, n,
    outcome)`` is called as each video finishes (progress lines).
    """
    annotations = parse_annotations(annotations_dir)
    plan = plan_download(annotations)
    if dry_run:
        summary = summarize([VideoOutcome(v, "planned") for v in plan], dry_run=True)
        summary["problems"] = annotations.problems
        summary["videos"] = [asdict(v) for v in plan]  # the plan itself: key, url, height, clips, ...
        return summary
    try:
        raw_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HDTF3DError(raw_dir, f"cannot create the output folder: {exc.strerror}") from exc
    outcomes: list[VideoOutcome | None] = [None] * len(plan)
    done, stop = 0, threading.Event()
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {pool.submit(fetch_one, v, raw_dir, config, stop): i for i, v in enumerate(plan)}
        try:
            for fut in as_completed(futures):
                outcomes[futures[fut]] = fut.result()
                done += 1
                if on_done is not None:
                    on_done(done, len(plan), fut.result())
        except BaseException:  # Ctrl-C: running transfers stop at their next progress report
            stop.set()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    final = [o for o in outcomes if o is not None]
    rows = ledger_rows(final)
    _write_atomic(raw_dir / LEDGER_NAME, "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    summary = summarize(final, dry_run=False)
    summary["problems"] = annotations.problems
    summary["ledger"] = str(raw_dir / LEDGER_NAME)
    summary["videos"] = [_outcome_row(o) for o in final]
    _write_atomic(raw_dir / SUMMARY_NAME, json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return summary


def _outcome_row(o: VideoOutcome) -> dict[str, Any]:
    row = asdict(o)
    row["key"] = row.pop("video")["key"]
    return row


def format_summary(summary: dict[str, Any]) -> str:
    """The human-readable table of :func:`summarize`'s dict."""
    lines = []
    head = "subset  videos  with_url  clips   hours"
    if not summary["dry_run"]:
        head += "  | got_videos  got_clips  got_hours  failed  reasons"
    lines.append(head)
    for name, b in [*summary["subsets"].items(), ("total", summary["total"])]:
        line = f"{name:<6}  {b['videos']:>6}  {b['with_url']:>8}  {b['clips']:>5}  {b['hours']:>6.2f}"
        if not summary["dry_run"]:
            got, failed = b["obtained"], b["failed"]
            reasons = ", ".join(f"{k} {v}" for k, v in failed["by_reason"].items()) or "-"
            line += (f"  | {got['videos']:>10}  {got['clips']:>9}  {got['hours']:>9.2f}  "
                     f"{failed['videos']:>6}  {reasons}")  # fmt: skip
        lines.append(line)
    if summary.get("problems"):
        lines.append(f"{len(summary['problems'])} annotation line(s) skipped: " + summary["problems"][0]
                     + (" ..." if len(summary["problems"]) > 1 else ""))  # fmt: skip
    if summary.get("ledger") and summary["total"]["failed"]["videos"]:
        lines.append(f"videos not obtained, with yt-dlp's reason: {summary['ledger']}")
    return "\n".join(lines)

"""Family ``memory``: peak RSS of ``track`` on a short vs a long input (the demo clip looped).

Each input is tracked in a fresh subprocess (``python -m benchmarks.memory VIDEO OUT END_S``);
the parent reads that child's own peak RSS from ``os.wait4``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchmarks.common import DEMO_CLIP, REPO, FamilyResult, Row, goal_row
from benchmarks.media_synth import loop_clip
from benchmarks.workbench import Workbench

TEN_MINUTES_S = 600.0


def track_in_child(video: Path, out_dir: Path, end_s: float) -> dict[str, Any]:
    """Track ``video`` up to ``end_s`` in a fresh interpreter; its result plus ``peak_rss_mb``."""
    cmd = [sys.executable, "-m", "benchmarks.memory", str(video), str(out_dir), repr(end_s)]
    with tempfile.TemporaryFile() as err_file:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=err_file)
        assert proc.stdout is not None
        out = proc.stdout.read()
        proc.stdout.close()
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own rusage, unlike RUSAGE_CHILDREN
        proc.returncode = os.waitstatus_to_exitcode(status)
        err_file.seek(0)
        err = err_file.read()
    if proc.returncode != 0:
        tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["(no stderr)"]
        raise RuntimeError(f"track child on {video.name} exited {proc.returncode}: {tail[0]}")
    result: dict[str, Any] = json.loads(out.decode().strip().splitlines()[-1])
    result["peak_rss_mb"] = usage.ru_maxrss / 1024.0  # Linux: kilobytes
    return result


def run(bench: Workbench) -> FamilyResult:
    """Peak RSS ratio long / short, growth per frame and its linear extrapolation to 10 minutes."""
    s = bench.settings
    res = FamilyResult("memory", "3. peak RSS short vs long")
    looped = loop_clip(DEMO_CLIP, bench.tmp / "looped.mp4", max(s.short_s, s.long_s))
    runs = {}
    for label, seconds in (("short", s.short_s), ("long", s.long_s)):
        runs[label] = track_in_child(looped, bench.tmp / f"memory_{label}", seconds)
        res.details[label] = {"seconds": seconds, **runs[label]}
    short, long = runs["short"], runs["long"]
    ratio = long["peak_rss_mb"] / short["peak_rss_mb"]
    res.rows.append(goal_row(f"peak RSS {s.long_s:g} s / {s.short_s:g} s input", ratio, "ratio", "<=", 1.2))
    res.rows.append(
        Row(f"peak RSS, {s.short_s:g} s input ({short['frames']} frames)", short["peak_rss_mb"], "MB")
    )
    res.rows.append(
        Row(f"peak RSS, {s.long_s:g} s input ({long['frames']} frames)", long["peak_rss_mb"], "MB")
    )
    extra_frames = long["frames"] - short["frames"]
    per_frame_kb = (long["peak_rss_mb"] - short["peak_rss_mb"]) * 1024.0 / extra_frames
    res.rows.append(Row("peak RSS growth per extra frame", per_frame_kb, "KB/frame"))
    if s.long_s < TEN_MINUTES_S:
        fps = long["frames"] / s.long_s
        ten_min = short["peak_rss_mb"] + per_frame_kb * (TEN_MINUTES_S * fps - short["frames"]) / 1024.0
        res.rows.append(
            Row(
                f"10 min / {s.short_s:g} s, EXTRAPOLATED linearly from the growth per frame",
                ten_min / short["peak_rss_mb"],
                "ratio",
            )
        )
    res.notes.append(
        f"inputs: the demo clip looped (packets remuxed with PyAV, audio kept) and cut at {s.short_s:g} s "
        f"and {s.long_s:g} s; the full 10-minute figure: "
        "`python -m benchmarks.run --only memory --long-minutes 10`"
    )
    res.notes.append("each input tracked in a fresh subprocess; peak RSS = that child's ru_maxrss (os.wait4)")
    return res


def _child(argv: list[str]) -> None:
    from hdtf3d.assets.registry import resolve_assets
    from pipelines.track import ClipSpec, TrackConfig, track_clip

    video, out_dir, end_s = Path(argv[0]), Path(argv[1]), float(argv[2])
    result = track_clip(
        ClipSpec(video, f"memory_{end_s:g}s", None, end_s), out_dir, TrackConfig(), resolve_assets()
    )
    print(json.dumps({"frames": result.num_frames, "wall_s": result.wall_s, "fps": result.fps}))


if __name__ == "__main__":
    _child(sys.argv[1:])

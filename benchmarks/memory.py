"""Family ``memory``: peak RSS of ``track`` on a short vs a long input (the demo clip looped).

Each input is tracked in a fresh subprocess (``python -m benchmarks.memory VIDEO OUT END_S``);
the child reports its own peak RSS (``VmHWM``, which starts fresh at exec).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

from benchmarks.common import DEMO_CLIP, REPO, FamilyResult, Row, goal_row
from benchmarks.media_synth import loop_clip
from benchmarks.workbench import Workbench

TEN_MINUTES_S = 600.0
SAMPLE_S = 0.02  #: RSS sampling period of the child, seconds


def track_in_child(video: Path, out_dir: Path, end_s: float) -> dict[str, Any]:
    """Track ``video`` up to ``end_s`` in a fresh interpreter; its result plus ``peak_rss_mb``."""
    cmd = [sys.executable, "-m", "benchmarks.memory", str(video), str(out_dir), repr(end_s)]
    with tempfile.TemporaryFile() as err_file:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=err_file)
        assert proc.stdout is not None
        out = proc.stdout.read()
        proc.stdout.close()
        _, status, _usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        err_file.seek(0)
        err = err_file.read()
    if proc.returncode != 0:
        tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["(no stderr)"]
        raise RuntimeError(f"track child on {video.name} exited {proc.returncode}: {tail[0]}")
    result: dict[str, Any] = json.loads(out.decode().strip().splitlines()[-1])
    # The child reports its own VmHWM: ru_maxrss of a fork+exec child also counts the pages it
    # inherited from this (large) parent before exec, which would hide the child's real peak.
    result["peak_rss_mb"] = result.pop("vm_hwm_mb")
    return result


def extrapolated_peak_mb(short: dict[str, Any], long: dict[str, Any], frames: int) -> float:
    """Peak RSS (MB) predicted for ``frames`` frames from two measured runs.

    Model: peak = max(measured peak of the long run, B + a * N), where B + a * N is the whole-clip
    phase's sampled peak (fit, smooth, write hold O(N) arrays); a, B from the two runs' tail peaks
    (a clipped at >= 0). The measured peak stands for the length-independent part (model loading).
    """
    dn = long["frames"] - short["frames"]
    a = max(0.0, (long["tail_peak_mb"] - short["tail_peak_mb"]) / dn) if dn > 0 else 0.0
    b = long["tail_peak_mb"] - a * long["frames"]
    return max(long["peak_rss_mb"], long["stream_peak_mb"], b + a * frames)


def run(bench: Workbench) -> FamilyResult:
    """Peak RSS ratio long / short, the whole-clip phase's growth per frame and a 10-minute extrapolation."""
    s = bench.settings
    res = FamilyResult("memory", "3. peak RSS short vs long")
    looped = loop_clip(DEMO_CLIP, bench.tmp / "looped.mp4", max(s.short_s, s.long_s))
    runs = {}
    for label, seconds in (("short", s.short_s), ("long", s.long_s)):
        runs[label] = {"seconds": seconds, **track_in_child(looped, bench.tmp / f"memory_{label}", seconds)}
        res.details[label] = runs[label]
    short, long = runs["short"], runs["long"]
    ratio = long["peak_rss_mb"] / short["peak_rss_mb"]
    res.rows.append(goal_row(f"peak RSS {s.long_s:g} s / {s.short_s:g} s input", ratio, "ratio", "<=", 1.2))
    for run_ in (short, long):
        res.rows.append(
            Row(f"peak RSS, {run_['seconds']:g} s input ({run_['frames']} frames)", run_["peak_rss_mb"], "MB")
        )
    dn = long["frames"] - short["frames"]
    growth_kb = (long["tail_peak_mb"] - short["tail_peak_mb"]) * 1024.0 / dn if dn > 0 else float("nan")
    res.rows.append(
        Row("whole-clip phase (fit, smooth, write) peak growth per extra frame", growth_kb, "KB/frame")
    )
    if s.long_s < TEN_MINUTES_S:
        fps = long["frames"] / s.long_s
        ten_min = extrapolated_peak_mb(short, long, round(TEN_MINUTES_S * fps))
        res.rows.append(
            Row(
                f"peak RSS 10 min / {s.short_s:g} s, EXTRAPOLATED (not measured)",
                ten_min / short["peak_rss_mb"],
                "ratio",
            )
        )
    res.notes.append(
        f"inputs: the demo clip looped (packets remuxed with PyAV, audio kept) and cut at {s.short_s:g} s "
        f"and {s.long_s:g} s; the full 10-minute figure: "
        "`python -m benchmarks.run --only memory --long-minutes 10`"
    )
    res.notes.append(
        "each input tracked in a fresh subprocess; peak RSS = that child's VmHWM (/proc); a "
        f"sampler thread ({SAMPLE_S * 1e3:.0f} ms) splits it into the streaming phase (decode -> encoders, "
        "per batch) and the whole-clip phase after the last batch"
    )
    res.notes.append(
        "the extrapolation assumes peak = max(the long run's measured peak, whole-clip peak growing linearly "
        "with frames, fitted to the two runs)"
    )
    return res


class RssSampler:
    """Background thread sampling this process's resident set (``/proc/self/statm``) every ``SAMPLE_S``.

    ``mark()`` closes the streaming phase (called after each batch): ``stream_peak`` is the peak up to the
    last mark, ``tail_peak`` the peak after it.
    """

    def __init__(self) -> None:
        self.page = os.sysconf("SC_PAGE_SIZE")
        self.current = self.stream_peak = self.tail_peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def rss(self) -> int:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * self.page

    def _loop(self) -> None:
        while not self._stop.wait(SAMPLE_S):
            self.sample()

    def sample(self) -> None:
        self.current = self.rss()
        self.tail_peak = max(self.tail_peak, self.current)

    def mark(self, _frames: int = 0) -> None:
        self.sample()
        self.stream_peak = max(self.stream_peak, self.tail_peak)
        self.tail_peak = self.current

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()


def vm_hwm_bytes() -> int:
    """This process's peak resident set since exec (``VmHWM`` of /proc/self/status), bytes."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmHWM in /proc/self/status")


def _child(argv: list[str]) -> None:
    from hdtf3d.assets.registry import resolve_assets
    from pipelines.track import ClipSpec, TrackConfig, track_clip

    video, out_dir, end_s = Path(argv[0]), Path(argv[1]), float(argv[2])
    spec = ClipSpec(video=video, clip_id=f"memory_{end_s:g}s", end_s=end_s)
    with RssSampler() as rss:
        result = track_clip(spec, out_dir, TrackConfig(), resolve_assets(), progress=rss.mark)
    mb = 1024.0 * 1024.0
    print(
        json.dumps(
            {
                "frames": result.num_frames,
                "wall_s": result.wall_s,
                "fps": result.fps,
                "stream_peak_mb": rss.stream_peak / mb,
                "tail_peak_mb": rss.tail_peak / mb,
                "vm_hwm_mb": vm_hwm_bytes() / mb,
            }
        )
    )


if __name__ == "__main__":
    _child(sys.argv[1:])

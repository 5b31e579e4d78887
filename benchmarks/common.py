"""Shared pieces of the benchmark harness: settings, result records, timing and Markdown output."""

from __future__ import annotations

import math
import os
import platform
import subprocess
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
DEMO_CLIP = REPO / "demo" / "hdtf_RD_Radio34_000.mp4"
SHARED_720P = REPO.parent / "shared" / "media" / "lp_s18_1280x720.mp4"
RESULTS_JSON = REPO / "benchmarks" / "results" / "latest.json"
NOISE_NOTE = (
    "shared machine: other engineers' jobs run at the same time, so absolute figures are noisy under "
    "load (see load_avg); ratios measured back to back in one run are the figures to compare"
)


@dataclass(frozen=True)
class BenchSettings:
    """Sizes of one harness run (``full()`` for ``make bench``, ``smoke()`` for the test)."""

    smoke: bool = False  #: tiny inputs, only checks that the harness works
    frames: int = 100  #: demo-clip frames for encoder_ratio, baseline, fitting and the 512^2 stages
    frames_720p: int = 64  #: frames of the 720p clip in the stage table
    short_s: float = 10.0  #: short input of the memory benchmark, seconds
    long_s: float = 60.0  #: long input of the memory benchmark, seconds
    dataset_clips: int = 8  #: clips of the dataset benchmark (divisible by its 1, 2 and 4 workers)
    dataset_clip_frames: int = 125  #: frames per dataset clip (5 s: the start-up does not dominate)
    rts_frames: int = 10_000  #: RTS smoother benchmark size (frames)
    rts_dims: int = 300  #: RTS smoother benchmark size (dimensions)
    repeats: int = 3  #: repetitions of the sub-second micro-benchmarks (median reported)
    e2e_repeats: int = 2  #: alternating repetitions of track / encoders alone / baseline (fastest kept)

    @staticmethod
    def full(long_s: float = 60.0) -> BenchSettings:
        return BenchSettings(long_s=long_s)

    @staticmethod
    def smoke_settings() -> BenchSettings:
        return BenchSettings(
            smoke=True,
            frames=10,
            frames_720p=4,
            short_s=0.2,
            long_s=0.4,
            dataset_clips=2,
            dataset_clip_frames=4,
            rts_frames=500,
            rts_dims=30,
            repeats=1,
            e2e_repeats=1,
        )


@dataclass(frozen=True)
class Row:
    """One printed figure: a ratio or a per-frame cost (or the absolute a goal is stated in)."""

    metric: str
    value: float
    unit: str
    goal: str = ""  #: e.g. ">= 0.8", empty when the figure has no goal
    met: bool | None = None  #: whether the goal is met (None: no goal)


def goal_row(metric: str, value: float, unit: str, op: str, target: float) -> Row:
    """A row with a goal ``value op target`` (op one of ">=", "<=")."""
    if op not in (">=", "<="):
        raise ValueError(f"op must be '>=' or '<=', got {op!r}")
    met = None if not math.isfinite(value) else (value >= target if op == ">=" else value <= target)
    return Row(metric, value, unit, f"{op} {target:g}", met)


@dataclass
class FamilyResult:
    """What one benchmark family reports."""

    name: str
    title: str
    rows: list[Row] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)  #: raw measurements (JSON only)
    table: tuple[list[str], list[list[str]]] | None = None  #: extra Markdown table (headers, rows)
    wall_s: float = 0.0
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["rows"] = [asdict(r) for r in self.rows]
        if self.table is not None:
            out["table"] = {"headers": self.table[0], "rows": self.table[1]}
        return out


def per_frame_ms(seconds: float, frames: int) -> float:
    """Milliseconds per frame (NaN for zero frames)."""
    return seconds * 1e3 / frames if frames > 0 else float("nan")


def timed(fn: Any, *args: Any, **kwargs: Any) -> tuple[Any, float]:
    """``(fn(*args, **kwargs), wall seconds)``."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def machine_info() -> dict[str, Any]:
    """Core count, CPU model, versions and load: printed with every run."""
    import numpy
    import onnxruntime

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        git = ["git", "rev-parse", "--short", "HEAD"]
        done = subprocess.run(git, cwd=Path(__file__).parent, capture_output=True, text=True, timeout=10)
        commit = done.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "git_commit": commit,
        "cpu_count": os.cpu_count(),
        "usable_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "cpu_model": cpu,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "onnxruntime": onnxruntime.__version__,
        "load_avg_start": [round(x, 2) for x in os.getloadavg()],
    }


def _fmt(value: float) -> str:
    if not math.isfinite(value):
        return "n/a"
    if abs(value) >= 100:
        return f"{value:.0f}"
    if abs(value) >= 10:
        return f"{value:.1f}"
    return f"{value:.3g}" if abs(value) < 0.01 else f"{value:.2f}"


def markdown_table(headers: list[str], rows: list[list[str]]) -> str:
    """A GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def render_markdown(machine: dict[str, Any], families: list[FamilyResult], settings: BenchSettings) -> str:
    """The whole report: header, one summary table, then each family's extra table and notes."""
    mode = "SMOKE (tiny inputs, figures meaningless)" if settings.smoke else "full"
    out = [
        f"# hdtf3d benchmarks — {machine['date']}",
        "",
        f"- machine: {machine['cpu_count']} CPU cores ({machine['usable_cores']} usable), "
        f"{machine['cpu_model']}; onnxruntime {machine['onnxruntime']}, Python {machine['python']}",
        f"- load average at start / end: {machine['load_avg_start']} / {machine.get('load_avg_end')}",
        f"- mode: {mode}",
        f"- note: {NOISE_NOTE}",
        "",
    ]
    rows = []
    for fam in families:
        if fam.error:
            rows.append([fam.title, "ERROR", "", "", fam.error])
        for r in fam.rows:
            met = "" if r.met is None else ("yes" if r.met else "**no**")
            rows.append([fam.title, r.metric, f"{_fmt(r.value)} {r.unit}".strip(), r.goal, met])
    out += [markdown_table(["benchmark", "figure", "value", "goal", "met"], rows), ""]
    for fam in families:
        if fam.table is None and not fam.notes:
            continue
        out.append(f"## {fam.title} ({fam.wall_s:.0f} s)")
        if fam.table is not None:
            out += ["", markdown_table(*fam.table)]
        out += [""] + [f"- {n}" for n in fam.notes] + [""]
    return "\n".join(out)


def auto_config(assets: Any) -> tuple[Any, Any, Any]:
    """What ``hdtf3d track`` runs by default (``--encoders auto``) with ``assets`` (an ``AssetSet``):
    ``(TrackConfig, the AssetSet it uses, EncoderChoice)``; with the demo assets, landmarks only."""
    from dataclasses import replace

    from hdtf3d.encoders.choice import choose_encoders
    from pipelines.track import TrackConfig, used_assets

    choice = choose_encoders("auto", assets, expression_fit=True)
    config = replace(TrackConfig(), encoders=choice.run)
    return config, used_assets(config, assets), choice

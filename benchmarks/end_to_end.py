"""Families ``encoder_ratio`` (track fps / encoder-only fps) and ``baseline`` (track vs per-frame).

Both use one ``track_clip`` run on the demo clip's first ``settings.frames`` frames (memoised, so
the two families compare against the very same run).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.baseline import run_per_frame
from benchmarks.common import DEMO_CLIP, FamilyResult, Row, goal_row, per_frame_ms
from benchmarks.workbench import Workbench, end_for_frames


def track_demo(bench: Workbench) -> Any:
    """``TrackResult`` of ``track_clip`` on the demo clip's first frames (run once per harness run)."""
    from pipelines.track import ClipSpec, TrackConfig, track_clip

    def go() -> Any:
        end = end_for_frames(DEMO_CLIP, bench.settings.frames)
        spec = ClipSpec(DEMO_CLIP, "bench_demo", None, end)
        return track_clip(spec, bench.tmp / "track", TrackConfig(), bench.assets)

    return bench.memo("track_demo", go)


def _stage_notes(result: Any) -> list[str]:
    parts = ", ".join(
        f"{k} {per_frame_ms(v, result.num_frames):.1f}" for k, v in result.stage_seconds.items()
    )
    loading = result.wall_s - sum(result.stage_seconds.values())
    return [
        f"track on {result.num_frames} frames of {Path(DEMO_CLIP).name}: {result.fps:.2f} fps end to end "
        f"(model loading, audio and metadata included)",
        f"track's own stage timer, ms/frame: {parts}; outside the stages (model loading, probe, audio, "
        f"hashing): {per_frame_ms(loading, result.num_frames):.1f}",
    ]


def run_encoder_ratio(bench: Workbench) -> FamilyResult:
    """Family 1: end-to-end ``track`` fps divided by the encoder stage's fps on the same clip's crops."""
    res = FamilyResult("encoder_ratio", "1. track / encoders alone")
    result = track_demo(bench)
    enc = bench.encoded("512")
    enc_fps = enc.frames_run / enc.seconds
    res.rows.append(goal_row("track fps / encoder-only fps", result.fps / enc_fps, "ratio", ">=", 0.8))
    res.rows.append(Row("track, end to end", per_frame_ms(result.wall_s, result.num_frames), "ms/frame"))
    res.rows.append(
        Row("encoders alone (E_c + E_e, batched)", per_frame_ms(enc.seconds, enc.frames_run), "ms/frame")
    )
    steady = sum(result.stage_seconds.values())
    res.rows.append(
        Row(
            "track stages only (no model loading) fps / encoder-only fps",
            (result.num_frames / steady) / enc_fps,
            "ratio",
        )
    )
    res.notes += _stage_notes(result)
    res.notes.append(
        f"encoder-only: the same clip's {enc.frames_run} crops, batch {bench.batch_size}, "
        "sessions opened as track opens them"
    )
    res.details = {"track": result.to_json(), "encoder_s": enc.seconds, "encoder_frames": enc.frames_run}
    return res


def run_baseline(bench: Workbench) -> FamilyResult:
    """Family 2: end-to-end ``track`` against the per-frame unbatched baseline on the same frames."""
    res = FamilyResult("baseline", "2. track vs per-frame baseline")
    result = track_demo(bench)
    base = run_per_frame(DEMO_CLIP, end_for_frames(DEMO_CLIP, bench.settings.frames), bench.assets)
    if base.frames != result.num_frames:
        raise RuntimeError(f"baseline saw {base.frames} frames, track {result.num_frames}")
    res.rows.append(
        goal_row("speed-up of track over the per-frame baseline", result.fps / base.fps, "x", ">=", 3.0)
    )
    res.rows.append(Row("per-frame baseline, end to end", per_frame_ms(base.wall_s, base.frames), "ms/frame"))
    res.rows.append(Row("track, end to end", per_frame_ms(result.wall_s, result.num_frames), "ms/frame"))
    res.notes.append(
        f"baseline: decode 1 frame -> detector every frame -> mesh + iris -> crop -> encoders at batch 1, "
        f"{base.found}/{base.frames} frames with a face; it skips fit, smoothing and writing, which track "
        "does, so the ratio is conservative"
    )
    res.details = {
        "baseline": {"frames": base.frames, "found": base.found, "wall_s": base.wall_s},
        "track_wall_s": result.wall_s,
    }
    return res

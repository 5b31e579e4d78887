"""Families ``encoder_ratio`` (track fps / encoder-only fps) and ``baseline`` (track vs per-frame).

Both use the same measurements on the demo clip's first ``settings.frames`` frames, taken once per
harness run: ``settings.e2e_repeats`` rounds of (``track_clip``, the encoder stage alone on the same
crops, the per-frame baseline), alternating so that load from other users hits all three alike; the
fastest of each is kept (the least disturbed run).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.baseline import BaselineResult, run_per_frame
from benchmarks.common import DEMO_CLIP, FamilyResult, Row, goal_row, per_frame_ms
from benchmarks.workbench import Workbench, end_for_frames


@dataclass(frozen=True)
class EndToEnd:
    """The fastest of the repeated runs, plus every run's wall seconds."""

    track: Any  #: pipelines.track.TrackResult of the fastest track run
    encoder_s: float  #: fastest encoder-only pass, seconds
    encoder_frames: int
    baseline: BaselineResult  #: fastest baseline run
    walls: dict[str, list[float]]  #: "track" / "encoders" / "baseline" -> seconds of every repeat


def measure(bench: Workbench) -> EndToEnd:
    """Run (or reuse) the alternating track / encoders / baseline rounds."""
    from pipelines.track import ClipSpec, TrackConfig, track_clip

    def go() -> EndToEnd:
        end = end_for_frames(DEMO_CLIP, bench.settings.frames)
        spec = ClipSpec(video=DEMO_CLIP, clip_id="bench_demo", end_s=end)
        tracks, bases, encs = [], [], []
        for _ in range(max(1, bench.settings.e2e_repeats)):
            tracks.append(track_clip(spec, bench.tmp / "track", TrackConfig(), bench.assets))
            encs.append(bench.encode_pass("512")[1])
            bases.append(run_per_frame(DEMO_CLIP, end, bench.assets))
        track = min(tracks, key=lambda r: r.wall_s)
        base = min(bases, key=lambda r: r.wall_s)
        if base.frames != track.num_frames:
            raise RuntimeError(f"baseline saw {base.frames} frames, track {track.num_frames}")
        walls = {
            "track": [r.wall_s for r in tracks],
            "encoders": encs,
            "baseline": [r.wall_s for r in bases],
        }
        frames = int(bench.perceived("512").crops.valid.sum())
        return EndToEnd(track, min(encs), frames, base, walls)

    result: EndToEnd = bench.memo("end_to_end", go)
    return result


def _stage_notes(m: EndToEnd) -> list[str]:
    r = m.track
    parts = ", ".join(f"{k} {per_frame_ms(v, r.num_frames):.1f}" for k, v in r.stage_seconds.items())
    outside = r.wall_s - sum(r.stage_seconds.values())
    return [
        f"track on {r.num_frames} frames of {Path(DEMO_CLIP).name}: {r.fps:.2f} fps end to end (model "
        f"loading, audio and metadata included); fastest of {len(m.walls['track'])} alternating rounds, "
        f"walls (s): " + "; ".join(f"{k} {', '.join(f'{x:.1f}' for x in v)}" for k, v in m.walls.items()),
        f"track's own stage timer, ms/frame: {parts}; outside the stages (model loading, probe, audio, "
        f"hashing): {per_frame_ms(outside, r.num_frames):.1f}",
    ]


def run_encoder_ratio(bench: Workbench) -> FamilyResult:
    """Family 1: end-to-end ``track`` fps divided by the encoder stage's fps on the same clip's crops."""
    res = FamilyResult("encoder_ratio", "1. track / encoders alone")
    m = measure(bench)
    r = m.track
    enc_fps = m.encoder_frames / m.encoder_s
    res.rows.append(goal_row("track fps / encoder-only fps", r.fps / enc_fps, "ratio", ">=", 0.8))
    res.rows.append(Row("track, end to end", per_frame_ms(r.wall_s, r.num_frames), "ms/frame"))
    res.rows.append(
        Row("encoders alone (E_c + E_e, batched)", per_frame_ms(m.encoder_s, m.encoder_frames), "ms/frame")
    )
    steady = sum(r.stage_seconds.values())
    res.rows.append(
        Row(
            "track stages only (no model loading) fps / encoder-only fps",
            (r.num_frames / steady) / enc_fps,
            "ratio",
        )
    )
    res.notes += _stage_notes(m)
    res.notes.append(
        f"encoder-only: the same clip's {m.encoder_frames} crops, batch {bench.batch_size}, warm sessions "
        "(the stage's steady-state throughput; track's own sessions start cold)"
    )
    res.details = {
        "track": r.to_json(),
        "encoder_s": m.encoder_s,
        "encoder_frames": m.encoder_frames,
        "walls": m.walls,
    }
    return res


def run_baseline(bench: Workbench) -> FamilyResult:
    """Family 2: end-to-end ``track`` against the per-frame unbatched baseline on the same frames."""
    res = FamilyResult("baseline", "2. track vs per-frame baseline")
    m = measure(bench)
    r, base = m.track, m.baseline
    res.rows.append(
        goal_row("speed-up of track over the per-frame baseline", r.fps / base.fps, "x", ">=", 3.0)
    )
    res.rows.append(Row("per-frame baseline, end to end", per_frame_ms(base.wall_s, base.frames), "ms/frame"))
    res.rows.append(Row("track, end to end", per_frame_ms(r.wall_s, r.num_frames), "ms/frame"))
    res.notes.append(
        f"baseline: decode 1 frame -> detector every frame -> mesh + iris -> crop -> encoders at batch 1, "
        f"{base.found}/{base.frames} frames with a face; it skips fit, smoothing and writing, which track "
        "does, so the ratio is conservative"
    )
    share = r.stage_seconds.get("encode", 0.0) / max(sum(r.stage_seconds.values()), 1e-9)
    res.notes.append(
        f"the encoders are {share:.0%} of track's stage time here: the speed-up is bounded by what batching "
        "gains the encoders, plus the detector and per-frame overheads the baseline pays"
    )
    res.details = {
        "baseline": {"frames": base.frames, "found": base.found, "wall_s": base.wall_s},
        "track_wall_s": r.wall_s,
        "walls": m.walls,
    }
    return res

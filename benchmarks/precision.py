"""Family ``precision``: ``track --precision auto`` against ``--precision fp32`` end to end at 512^2.

Both run ``track_clip`` on the demo clip's first ``settings.frames`` frames (512x512), alternating
fp32 / auto for ``settings.e2e_repeats`` rounds so load from other users hits both alike; the fastest
of each is kept. Every row names the precision, runtime and version it used (the shard's
``encoder_runtime``), and the notes give auto's reason and its parity with fp32.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from benchmarks.common import DEMO_CLIP, FamilyResult, Row, goal_row, per_frame_ms
from benchmarks.workbench import Workbench, end_for_frames

PRECISIONS = ("fp32", "auto")


def _config(precision: str) -> Any:
    from pipelines.track import TrackConfig

    config = TrackConfig()
    return replace(config, encoder_session=replace(config.encoder_session, precision=precision))


def run(bench: Workbench) -> FamilyResult:
    """fps of track with the encoders in fp32 and in auto's choice; goal: auto >= 3x fp32."""
    from pipelines.track import ClipSpec, encoder_plan, track_clip

    res = FamilyResult("precision", "6. encoder precision: track --precision auto vs fp32 (512x512)")
    end_s = end_for_frames(DEMO_CLIP, bench.settings.frames)
    spec = ClipSpec(video=DEMO_CLIP, clip_id="bench_precision", end_s=end_s)
    runs: dict[str, list[Any]] = {p: [] for p in PRECISIONS}
    for _ in range(max(1, bench.settings.e2e_repeats)):
        for precision in PRECISIONS:
            out = bench.tmp / f"precision_{precision}"
            runs[precision].append(track_clip(spec, out, _config(precision), bench.assets))
    best = {p: min(r, key=lambda x: x.wall_s) for p, r in runs.items()}
    for precision in PRECISIONS:
        r = best[precision]
        res.rows.append(Row(f"track --precision {precision} [{r.encoder_runtime}]", r.fps, "frames/s"))
        res.rows.append(
            Row(
                f"  encode stage, --precision {precision}",
                per_frame_ms(r.stage_seconds.get("encode", float("nan")), r.num_frames),
                "ms/frame",
            )
        )
    speedup = best["auto"].fps / best["fp32"].fps
    res.rows.append(goal_row("speed-up of --precision auto over fp32, end to end", speedup, "x", ">=", 3.0))
    plan = encoder_plan(_config("auto"), bench.assets)
    res.notes.append(f"auto -> {plan.label}: {plan.reason}")
    if plan.parity is not None:
        worst = sorted(plan.parity["outputs"].items(), key=lambda kv: -kv[1]["rel_rms"])[:3]
        res.notes.append(
            "parity with fp32 on 32 real crops (rel RMS / error over crop-to-crop spread): "
            + "; ".join(f"{k} {v['rel_rms']:.3g} / {v['err_over_spread']:.2g}" for k, v in worst)
        )
    res.notes.append(
        f"{best['fp32'].num_frames} frames, fastest of {bench.settings.e2e_repeats} alternating rounds; "
        "walls (s): "
        + "; ".join(f"{p} {', '.join(f'{x.wall_s:.1f}' for x in runs[p])}" for p in PRECISIONS)
        + " (first rounds include model loading)"
    )
    res.details = {p: best[p].to_json() for p in PRECISIONS} | {"plan": plan.describe()}
    return res

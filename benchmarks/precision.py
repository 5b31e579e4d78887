"""Family ``precision``: ``track --precision auto`` against ``--precision fp32`` end to end at 512^2.

Both run ``track_clip`` on the demo clip's first ``settings.frames`` frames (512x512), alternating
fp32 / auto for ``settings.e2e_repeats`` rounds so load from other users hits both alike; the fastest
of each is kept. Then the issue's figure: whole ``hdtf3d track --encoders on`` processes of a 10 s clip
(the demo clip looped, ``settings.short_s``), each precision warmed once on a 1-frame clip (bytecode;
the model caches are warm from the in-process runs), alternating, fastest of each. Every row names the
precision, runtime and version it used (the shard's ``encoder_runtime``), and the notes give auto's
reason and its parity with fp32.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from benchmarks.common import DEMO_CLIP, FamilyResult, Row, goal_row, per_frame_ms
from benchmarks.media_synth import encode_clip, loop_clip
from benchmarks.process_runs import ProcessRun, child_env, track_process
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
    res.rows.append(Row("speed-up of --precision auto over fp32, in process", speedup, "x"))
    whole = _whole_processes(bench)
    clip_s = f"{bench.settings.short_s:g} s clip"
    for precision in PRECISIONS:
        label = f"hdtf3d track --precision {precision}, whole process, {clip_s}"
        res.rows.append(Row(label, whole[precision].wall_s, "s"))
    ratio = whole["fp32"].wall_s / whole["auto"].wall_s
    label = f"speed-up of --precision auto over fp32, whole processes, {clip_s}"
    res.rows.append(goal_row(label, ratio, "x", ">=", 3.0))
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
    walls = (f"{p} {whole[p].wall_s:.1f} ({whole[p].cpu_s:.1f} CPU)" for p in PRECISIONS)
    res.notes.append("whole processes, fastest of each (s): " + "; ".join(walls))
    res.details = {p: best[p].to_json() for p in PRECISIONS} | {"plan": plan.describe()}
    res.details["whole_process"] = {p: whole[p].to_json() for p in PRECISIONS}
    return res


def _whole_processes(bench: Workbench) -> dict[str, ProcessRun]:
    """The fastest whole ``hdtf3d track --encoders on --precision P`` of the looped clip, per precision."""
    seconds = bench.settings.short_s
    clip = loop_clip(DEMO_CLIP, bench.tmp / "precision_loop.mp4", seconds)
    one = encode_clip(DEMO_CLIP, bench.tmp / "precision_1frame.mp4", 0, 1)
    env = child_env(bench.tmp / "precision_pycache")
    for precision in PRECISIONS:  # bytecode and the model caches, before anything is timed
        track_process(one, bench.tmp / f"precision_warm_{precision}", env, "--encoders", "on",
                      "--precision", precision)  # fmt: skip
    runs: dict[str, list[ProcessRun]] = {p: [] for p in PRECISIONS}
    for k in range(max(1, bench.settings.e2e_repeats)):
        for precision in PRECISIONS:
            args = ("--encoders", "on", "--precision", precision, "--end", f"{seconds:.6f}")
            out = bench.tmp / f"precision_whole_{precision}_{k}"
            runs[precision].append(track_process(clip, out, env, *args))
    return {p: min(r, key=lambda x: x.wall_s) for p, r in runs.items()}

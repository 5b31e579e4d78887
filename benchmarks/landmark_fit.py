"""Family ``landmark_fit``: the landmark fit stage (expression, jaw, eyes, clip shape) ms/frame and the
lip figures of the stored geometry (hdtf3d.fitting.lip_metrics) on the demo clip, fit on vs off."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from benchmarks.common import FamilyResult, goal_row, per_frame_ms, timed
from benchmarks.workbench import Workbench


def _fit(bench: Workbench, name: str, enabled: bool) -> tuple[Any, float, int]:
    """fit_clip on clip ``name``'s measurements: (FittedClip, seconds, frames)."""
    from hdtf3d.face_model.loaded import load_face_assets
    from hdtf3d.fitting.clip_measurements import MeasurementsBuilder
    from hdtf3d.fitting.clip_stage import fit_clip
    from hdtf3d.stage_timer import StageTimer
    from pipelines.track import TrackConfig

    seen = bench.perceived(name)
    meas = MeasurementsBuilder()
    meas.append(seen.frames, seen.track, seen.crops, bench.encoded(name).codes)
    face = load_face_assets(bench.assets.path("face_model"), bench.assets.path("mediapipe_embedding"))
    config = TrackConfig()
    config = replace(config, expression_fit=replace(config.expression_fit, enabled=enabled))
    clip = meas.finish()
    fitted, seconds = timed(fit_clip, clip, seen.image_size, face, config.clip_fit(), "demo", StageTimer())
    return fitted, seconds, seen.num_frames


def run(bench: Workbench) -> FamilyResult:
    """Landmark fit stage cost (fit + smooth with the stage on minus off, fastest of ``repeats``
    alternating runs each) and the lip figures."""
    res = FamilyResult("landmark_fit", "6. landmark fit (expression, jaw, eyes, shape)")
    t_on, t_off = [], []
    for _ in range(max(1, bench.settings.repeats)):  # alternating, fastest of each kept
        on, seconds, n = _fit(bench, "512", True)
        t_on.append(seconds)
        off, seconds, _ = _fit(bench, "512", False)
        t_off.append(seconds)
    stage_ms = per_frame_ms(min(t_on) - min(t_off), n)
    res.rows.append(goal_row("landmark fit stage (fit+smooth on - off)", stage_ms, "ms/frame", "<=", 5.0))
    lip, lip_off = on.stats["lip"], off.stats["lip"]
    res.rows.append(goal_row("inner-lip opening r, model vs detected", lip["lip_r"], "1", ">=", 0.95))
    res.rows.append(goal_row("inner-lip error / face width (mean)", 100 * lip["lip_err_rel"], "%", "<=", 0.6))
    res.rows.append(
        goal_row("all-landmark error / face width (median)", 100 * lip["all_err_rel"], "%", "<=", 0.8)
    )
    acc = lip["lip_acc_model_px"] / lip["lip_acc_detected_px"]
    res.rows.append(goal_row("lip acceleration, model / detected", acc, "1", "<=", 1.0))
    res.details = {"frames": n, "fit_smooth_on_s": t_on, "fit_smooth_off_s": t_off, "lip_on": lip,
                   "lip_off": lip_off, "expression_fit": on.fit_info}  # fmt: skip
    res.notes.append(
        f"demo clip, first {n} frames, demo assets (zero-mean priors); fit off (encoder psi): "
        f"lip r {lip_off['lip_r']:.2f}, lip error {100 * lip_off['lip_err_rel']:.2f} %; track fps with the "
        "stage on is the end-to-end family's figure (the stage is on by default)"
    )
    return res

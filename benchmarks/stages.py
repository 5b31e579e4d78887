"""Family ``stages``: ms/frame of every stage of ``track`` at 512^2 (demo clip) and 720p.

Decode, tracker, crop and encoders are timed while the workbench runs them batch by batch; detection
and landmarks are also timed on their own per frame (the tracker runs the detector only when it has
lost the face, so its cost is mostly mesh + iris); fit and smooth come from the pipeline's own
``fit_clip`` stage timer.
"""

from __future__ import annotations

import math
import time

import numpy as np

from benchmarks.common import FamilyResult, Row, per_frame_ms
from benchmarks.workbench import Workbench
from hdtf3d.perception.face_mesh import roi_from_landmarks

CLIPS = ("512", "720p")


def detection_seconds(bench: Workbench, name: str) -> tuple[float, int]:
    """Wall time of the detector (full range, short-range fallback) on every frame, and the frame count."""
    images = bench.perceived(name).frames.images
    t0 = time.perf_counter()
    for image in images:
        bench.tracker.detect(image)
    return time.perf_counter() - t0, len(images)


def landmark_seconds(bench: Workbench, name: str) -> tuple[float, float, int]:
    """Wall time of face mesh and of iris (both eyes) on the tracked frames, ROI from that frame's points.

    Returns (mesh seconds, iris seconds, frames timed).
    """
    seen = bench.perceived(name)
    config = bench.tracker.config
    mesh_s = iris_s = 0.0
    frames = np.flatnonzero(seen.track.found)
    for i in frames:
        image = seen.frames.images[i]
        roi = roi_from_landmarks(seen.track.landmarks[i].astype(np.float64), config.roi_scale_landmarks)
        t0 = time.perf_counter()
        mesh = bench.tracker.mesh.run(image, roi)
        t1 = time.perf_counter()
        bench.tracker.iris.run(image, mesh.points)
        iris_s += time.perf_counter() - t1
        mesh_s += t1 - t0
    return mesh_s, iris_s, len(frames)


def fit_smooth_seconds(bench: Workbench, name: str) -> dict[str, float]:
    """The pipeline's fit and smooth stage times on the clip's measurements (seconds per stage)."""
    from hdtf3d.face_model.loaded import load_face_assets
    from hdtf3d.fitting.clip_measurements import MeasurementsBuilder
    from hdtf3d.fitting.clip_stage import fit_clip
    from hdtf3d.stage_timer import StageTimer
    from pipelines.track import TrackConfig

    seen = bench.perceived(name)
    meas = MeasurementsBuilder()
    meas.append(seen.frames, seen.track, seen.crops, bench.encoded(name).codes)
    timer = StageTimer()
    face = load_face_assets(bench.assets.path("face_model"), bench.assets.path("mediapipe_embedding"))
    fit_clip(meas.finish(), seen.image_size, face, TrackConfig().clip_fit(), "demo", timer)
    return dict(timer.seconds)


def stage_costs(bench: Workbench, name: str) -> dict[str, float]:
    """Stage -> ms/frame for clip ``name``."""
    seen = bench.perceived(name)
    n = seen.num_frames
    enc = bench.encoded(name)
    det_s, det_n = detection_seconds(bench, name)
    mesh_s, iris_s, lm_n = landmark_seconds(bench, name)
    fit = fit_smooth_seconds(bench, name)
    return {
        "decode": per_frame_ms(seen.decode_s, n),
        "detection (every frame)": per_frame_ms(det_s, det_n),
        "landmarks: mesh": per_frame_ms(mesh_s, lm_n),
        "landmarks: iris (2 eyes)": per_frame_ms(iris_s, lm_n),
        "tracker as run by track (detect on loss + mesh + iris + checks)": per_frame_ms(seen.track_s, n),
        "crop": per_frame_ms(seen.crop_s, n),
        "encoders (E_c + E_e, batched)": per_frame_ms(enc.seconds, enc.frames_run),
        "fit (face model landmarks + camera)": per_frame_ms(fit.get("fit", math.nan), n),
        "smooth (RTS, all groups)": per_frame_ms(fit.get("smooth", math.nan), n),
    }


#: stages summed into the per-frame total of the pipeline (detection alone is inside the tracker)
PIPELINE_STAGES = (
    "decode",
    "tracker as run by track (detect on loss + mesh + iris + checks)",
    "crop",
    "encoders (E_c + E_e, batched)",
    "fit (face model landmarks + camera)",
    "smooth (RTS, all groups)",
)


def run(bench: Workbench) -> FamilyResult:
    """The per-stage table at both resolutions."""
    res = FamilyResult("stages", "6. per-stage cost")
    costs: dict[str, dict[str, float]] = {}
    sizes: dict[str, str] = {}
    for name in CLIPS:
        costs[name] = stage_costs(bench, name)
        w, h = bench.perceived(name).image_size
        sizes[name] = f"{w}x{h}"
        costs[name]["total (pipeline stages)"] = sum(costs[name][k] for k in PIPELINE_STAGES)
        res.details[name] = {
            "video": str(bench.perceived(name).video),
            "size": sizes[name],
            "frames": bench.perceived(name).num_frames,
            "face_found_ratio": float(bench.perceived(name).track.found.mean()),
            "ms_per_frame": costs[name],
        }
    stages = list(costs[CLIPS[0]])
    headers = ["stage"] + [f"{sizes[c]} ms/frame ({bench.perceived(c).num_frames} frames)" for c in CLIPS]
    rows = [[s] + [f"{costs[c][s]:.2f}" for c in CLIPS] for s in stages]
    res.table = (headers, rows)
    for c in CLIPS:
        res.rows.append(
            Row(f"all stages per frame at {sizes[c]}", costs[c]["total (pipeline stages)"], "ms/frame")
        )
        enc_share = costs[c]["encoders (E_c + E_e, batched)"] / costs[c]["total (pipeline stages)"]
        res.rows.append(Row(f"encoder share of the stage total at {sizes[c]}", enc_share, "ratio"))
    res.notes.append(
        "fit and smooth costs are per clip amortised over its frames (the focal estimate and "
        "the smoother see the whole clip), so they shrink on longer clips"
    )
    res.notes.append(f"720p input: {res.details['720p']['video']}")
    return res

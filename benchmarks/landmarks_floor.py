"""The physical floor of the landmarks-only stage loop (family ``landmarks_only``).

What cannot be removed from a frame: decoding it, the face mesh and the iris model (both eyes) on it,
the detector whenever the face was lost, the whole-clip fit (fit + smooth) and writing the shard.
Each model is timed alone on the very LiteRT interpreter ``track`` loaded (warm, a fixed random input
of its own shape: set_tensor + invoke + get_tensor, nothing of hdtf3d's pre/post-processing), and
decode alone over the same frames with the same decode config; fit and write are the run's own.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import Row, per_frame_ms
from benchmarks.workbench import Workbench

#: PerceptionModels field -> what the table calls it
MODEL_NAMES = {
    "detector_full": "face detector, full range",
    "detector_short": "face detector, short range (fallback)",
    "face_mesh": "face mesh",
    "iris": "iris (one eye)",
}
#: stage-timer entries the floor keeps as measured (they cannot be removed)
KEPT_STAGES = ("fit", "smooth", "write")


@dataclass(frozen=True)
class Floors:
    """Per-call ms of each model alone, decode alone ms/frame, and the threads the models ran with."""

    model_ms: dict[str, float]  #: PerceptionModels field -> ms per call
    decode_ms: float  #: ms/frame
    decode_frames: int
    threads: int  #: LiteRT threads of track's interpreters
    mesh_ms_all_cores: float  #: the face mesh alone on a fresh interpreter with every usable core
    cores: int

    def perception_ms(self, calls: dict[str, int], frames: int) -> float:
        """The counted model calls at the models' own cost, ms per frame."""
        return sum(self.model_ms[k] * n for k, n in calls.items()) / max(frames, 1)

    def stage_floor_ms(self, loop: Any) -> float:
        """decode alone + model calls alone + the run's fit, smooth and write, ms/frame."""
        kept = sum(loop.result.stage_seconds.get(s, 0.0) for s in KEPT_STAGES)
        return self.decode_ms + self.perception_ms(loop.calls, loop.frames) + per_frame_ms(kept, loop.frames)

    def rows(self) -> list[Row]:
        out = [Row(f"  {MODEL_NAMES[k]} model alone", v, "ms/call") for k, v in self.model_ms.items()]
        out.append(
            Row(
                f"  face mesh model alone at {self.cores} threads (track: {self.threads})",
                self.mesh_ms_all_cores,
                "ms/call",
            )
        )
        out.append(Row("  decode alone", self.decode_ms, "ms/frame"))
        return out

    def calls_note(self, loop: Any) -> str:
        per = ", ".join(f"{MODEL_NAMES[k]} {n} ({n / loop.frames:.2f}/frame)" for k, n in loop.calls.items())
        return (
            f"model calls counted in the fastest run ({loop.frames} frames): {per}; models alone: warm "
            f"LiteRT interpreters as track loaded them ({self.threads} thread(s) each: the producer share "
            f"of {self.cores} cores, hdtf3d.threads.split_for_overlap), fixed random input, fastest of the "
            "repeats of a block of calls; decode alone over the same frames, same decode config"
        )

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def model_ms(model: Any, calls: int, repeats: int, seed: int = 0) -> float:
    """ms per ``model.run`` on a fixed random input of its shape: fastest block of ``calls`` calls."""
    lo, hi = (-1.0, 1.0) if "detection" in Path(model.path).name else (0.0, 1.0)
    tensor = np.random.default_rng(seed).uniform(lo, hi, model.input_shape).astype(np.float32)
    for _ in range(3):  # warm: first invokes pay XNNPACK's set-up
        model.run(tensor)
    best = float("inf")
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        for _ in range(calls):
            model.run(tensor)
        best = min(best, (time.perf_counter() - t0) / calls)
    return best * 1e3


def decode_ms(video: Path, end_s: float | None, config: Any, repeats: int) -> tuple[float, int]:
    """Fastest of ``repeats`` decodes of ``[0, end_s)`` of ``video`` as track decodes it: (ms/frame,
    frames)."""
    from hdtf3d.media.decode import iter_frame_batches

    best, frames = float("inf"), 0
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        frames = sum(
            len(b) for b in iter_frame_batches(video, config.batch_size, None, end_s, config=config.decode)
        )
        best = min(best, time.perf_counter() - t0)
    return per_frame_ms(best, frames), frames


def measure_floors(bench: Workbench, config: Any, assets: Any, video: Path, end_s: float | None) -> Floors:
    """Every model alone on track's own (cached) interpreters, the mesh at every core, decode alone."""
    from hdtf3d import threads
    from hdtf3d.perception.runtime import TfliteModel
    from pipelines.track import loaded_models

    s = bench.settings
    calls = 5 if s.smoke else 100
    perception = loaded_models(assets, config.encoders, config.encoder_session).perception
    ms = {f.name: model_ms(getattr(perception, f.name), calls, s.repeats) for f in fields(perception)}
    cores = threads.usable_cores()
    mesh_all = model_ms(TfliteModel(perception.face_mesh.path, cores), calls, s.repeats)
    split = threads.split_for_overlap(threads.ThreadBudget(intra_op=threads.current().intra_op))
    dec, frames = decode_ms(video, end_s, config, s.repeats)
    return Floors(ms, dec, frames, split.producer, mesh_all, cores)


def floor_table(loop: Any, floors: Floors) -> tuple[list[str], list[list[str]]]:
    """Stage | track's stage timer | floor, ms/frame (a stage that can be removed has floor 0)."""
    st, n = loop.result.stage_seconds, loop.frames
    perception = floors.perception_ms(loop.calls, n)
    rows: list[tuple[str, float, float, str]] = [
        ("decode", per_frame_ms(st.get("decode", 0.0), n), floors.decode_ms, "decode alone"),
        (
            "perception (detect on loss, mesh, iris, checks)",
            per_frame_ms(st.get("perception", 0.0), n),
            perception,
            "the counted model calls, each model alone",
        ),
    ]
    for stage in KEPT_STAGES:
        ms = per_frame_ms(st.get(stage, 0.0), n)
        rows.append((stage, ms, ms, "as measured (cannot be removed)"))
    for stage in sorted(set(st) - {"decode", "perception", *KEPT_STAGES}):
        rows.append((stage, per_frame_ms(st[stage], n), 0.0, "not in the floor"))
    rows.append(("total", per_frame_ms(sum(st.values()), n), floors.stage_floor_ms(loop), ""))
    headers = ["stage", f"track, ms/frame ({n} frames)", "floor, ms/frame", "floor is"]
    return headers, [[name, f"{a:.2f}", f"{b:.2f}", why] for name, a, b, why in rows]

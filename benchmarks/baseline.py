"""A straightforward per-frame pipeline, the reference ``track`` is measured against.

Built from the same stage classes and assets as ``track``, but the obvious way: decode one frame,
detect the face on every frame (no tracking from the previous landmarks), mesh + iris from the
detection, crop, run both encoders on that single crop (batch size 1), next frame.  It stops after
the encoders: it does no camera fit, no smoothing and writes nothing, so ``track`` does strictly
more work than this baseline.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

from hdtf3d.assets.registry import AssetSet
from hdtf3d.encoders.runtime import EmocaEncoders, EncoderConfig
from hdtf3d.media.decode import iter_frame_batches
from hdtf3d.perception.crop import make_encoder_crops
from hdtf3d.perception.tracker import FaceTracker, PerceptionModels


@dataclass(frozen=True)
class BaselineResult:
    """frames processed, frames with a face, wall seconds (model loading included, as in ``track``)."""

    frames: int
    found: int
    wall_s: float

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else float("nan")


def run_per_frame(video: Path, end_s: float | None, assets: AssetSet) -> BaselineResult:
    """Run the per-frame baseline over ``video`` up to ``end_s`` seconds."""
    t0 = time.perf_counter()
    tracker = FaceTracker(PerceptionModels.from_assets(assets))
    encoders = EmocaEncoders(
        assets.path("encoder_coarse"),
        assets.path("encoder_expression"),
        replace(EncoderConfig(), batch_size=1),
    )
    frames = found = 0
    for frame in iter_frame_batches(video, 1, None, end_s):
        tracker.reset()  # forget the previous frame: the detector runs on every frame
        track = tracker.run(frame)
        encoders.run(make_encoder_crops(frame, track))
        frames += 1
        found += int(track.found[0])
    return BaselineResult(frames, found, time.perf_counter() - t0)

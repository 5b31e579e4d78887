"""Expensive things several benchmark families share within one run, each computed once.

The demo clip's first ``settings.frames`` frames are decoded, tracked, cropped and encoded once; the
encoder-only timing, the stage table, the camera-fit benchmark and the end-to-end ratios all reuse
them, so every ratio compares measurements of the same frames taken in the same run.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from benchmarks.common import DEMO_CLIP, SHARED_720P, BenchSettings, timed
from benchmarks.media_synth import encode_clip
from hdtf3d.assets.registry import AssetSet, resolve_assets
from hdtf3d.encoders.runtime import EmocaEncoders, EncoderConfig
from hdtf3d.media.decode import iter_frame_batches, probe_video
from hdtf3d.perception.crop import make_encoder_crops
from hdtf3d.perception.tracker import FaceTracker, PerceptionModels
from hdtf3d.types import EncoderCrops, FaceTrack, FlameCodes, FrameBatch

T = TypeVar("T")


def concat(parts: list[T]) -> T:
    """Concatenate same-typed batch dataclasses (FrameBatch, FaceTrack, ...) along the frame axis."""
    kind = type(parts[0])
    return kind(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(kind)})  # type: ignore[arg-type]


def end_for_frames(video: Path, frames: int) -> float:
    """An ``end_s`` that keeps exactly the first ``frames`` frames of a constant-rate ``video``."""
    return (frames - 0.5) / probe_video(video).fps


@dataclass(frozen=True)
class Perceived:
    """One clip's first frames through decode -> tracker -> crops, with each stage's wall time.

    frames.images (N, H, W, 3); track: FaceTrack (N, ...); crops: EncoderCrops (N, ...).
    """

    video: Path
    frames: FrameBatch
    track: FaceTrack
    crops: EncoderCrops
    decode_s: float
    track_s: float
    crop_s: float

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height)."""
        return int(self.frames.images.shape[2]), int(self.frames.images.shape[1])


@dataclass(frozen=True)
class Encoded:
    """Encoder outputs of a Perceived clip and the wall time of the batched encoder stage alone."""

    codes: FlameCodes
    seconds: float
    frames_run: int  #: frames with a valid crop (the only ones the encoders run on)


class Workbench:
    """Lazily loaded assets/models and per-clip caches of one harness run."""

    def __init__(self, settings: BenchSettings, tmp: Path, batch_size: int = 32) -> None:
        self.settings = settings
        self.tmp = tmp
        self.batch_size = batch_size
        self._perceived: dict[str, Perceived] = {}
        self._encoded: dict[str, Encoded] = {}
        self._cache: dict[str, Any] = {}

    @cached_property
    def assets(self) -> AssetSet:
        return resolve_assets()

    @cached_property
    def tracker(self) -> FaceTracker:
        return FaceTracker(PerceptionModels.from_assets(self.assets))

    @cached_property
    def encoders(self) -> EmocaEncoders:
        # EncoderConfig() is TrackConfig's default encoder config
        return EmocaEncoders(
            self.assets.path("encoder_coarse"), self.assets.path("encoder_expression"), EncoderConfig()
        )

    def clip(self, name: str) -> tuple[Path, int]:
        """(video, frames) of an input: "512" (demo clip) or "720p" (shared clip or a letterboxed upscale)."""
        if name == "512":
            return DEMO_CLIP, self.settings.frames
        if name != "720p":
            raise KeyError(name)
        n = self.settings.frames_720p
        if SHARED_720P.is_file():
            return SHARED_720P, n
        dst = self.tmp / "demo_1280x720.mp4"
        if not dst.is_file():
            encode_clip(DEMO_CLIP, dst, 0, n, (1280, 720), letterbox=True)
        return dst, n

    def perceived(self, name: str) -> Perceived:
        """Decode, track and crop the first frames of clip ``name`` (cached)."""
        if name not in self._perceived:
            video, n = self.clip(name)
            batches: list[FrameBatch] = []
            stream = iter_frame_batches(video, self.batch_size, None, end_for_frames(video, n))
            decode_s = track_s = crop_s = 0.0
            tracks, crops = [], []
            self.tracker.reset()
            while True:
                batch, dt = timed(next, stream, None)
                decode_s += dt
                if batch is None:
                    break
                track, dt = timed(self.tracker.run, batch)
                track_s += dt
                crop, dt = timed(make_encoder_crops, batch, track)
                crop_s += dt
                batches.append(batch)
                tracks.append(track)
                crops.append(crop)
            if not batches:
                raise RuntimeError(f"{video}: no frames decoded")
            self._perceived[name] = Perceived(
                video, concat(batches), concat(tracks), concat(crops), decode_s, track_s, crop_s
            )
        return self._perceived[name]

    def encode_pass(self, name: str) -> tuple[FlameCodes, float]:
        """One batched encoder pass over clip ``name``'s crops (not cached): (codes, wall seconds)."""
        crops = self.perceived(name).crops
        parts, seconds = [], 0.0
        for s in range(0, len(crops.valid), self.batch_size):
            sl = slice(s, s + self.batch_size)
            part = EncoderCrops(crops.images[sl], crops.affine[sl], crops.valid[sl])
            codes, dt = timed(self.encoders.run, part)
            seconds += dt
            parts.append(codes)
        return concat(parts), seconds

    def encoded(self, name: str) -> Encoded:
        """The encoder stage alone on clip ``name``'s crops, batched as in ``track`` (cached)."""
        if name not in self._encoded:
            codes, seconds = self.encode_pass(name)
            self._encoded[name] = Encoded(codes, seconds, int(self.perceived(name).crops.valid.sum()))
        return self._encoded[name]

    def memo(self, key: str, fn: Any) -> Any:
        """``fn()`` computed once per run under ``key`` (e.g. the end-to-end track of the demo clip)."""
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

"""The frame loop of one clip: the models it needs, decode -> detect -> landmarks -> crop -> encode.

Decode + perception + crop of batch k+1 run in a second thread while the encoders work on batch k
(``hdtf3d.threads.prefetch``, one batch ahead; the thread budget is split by
``hdtf3d.threads.split_for_overlap``); results do not depend on the overlap. Only per-frame
measurements are kept (:class:`hdtf3d.fitting.clip_measurements.ClipMeasurements`), never pixels.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d import threads as thread_budget
from hdtf3d.assets.registry import AssetSet
from hdtf3d.encoders.choice import ENCODER_ASSETS
from hdtf3d.encoders.runtime import EmocaEncoders, EncoderConfig, PrecisionPlan
from hdtf3d.errors import MediaError, NoFaceError
from hdtf3d.face_model.loaded import FaceAssets, load_face_assets
from hdtf3d.fitting.clip_measurements import CODE_WIDTHS, ClipMeasurements, MeasurementsBuilder
from hdtf3d.fitting.clip_stage import EncoderOutputs
from hdtf3d.fitting.landmark_basis import shared_landmark_bases
from hdtf3d.media.decode import DecodeConfig, DecodeStats, TruncatedMediaError, iter_frame_batches
from hdtf3d.perception.crop import CropConfig, make_encoder_crops
from hdtf3d.perception.plausibility import rejection_note
from hdtf3d.perception.tracker import FaceTracker, PerceptionConfig, PerceptionModels
from hdtf3d.quality.shots import SIGNATURE_SIZE, CutWatch, ShotConfig, frame_signature
from hdtf3d.stage_timer import StageTimer
from hdtf3d.types import EncoderCrops, FaceTrack, FrameBatch

ProgressFn = Callable[[int], None]


@dataclass(frozen=True)
class LoadedModels:
    """Every model one clip needs, loaded once per process and reused across clips."""

    perception: PerceptionModels
    encoders: EmocaEncoders | None  #: None in landmarks-only mode (TrackConfig.encoders False)
    face_files: tuple[Path, Path]  #: the face model and its MediaPipe embedding (``face``)

    @property
    def face(self) -> FaceAssets:
        """The face model and embedding, loaded on first use, once per process (the frame loop loads
        it while its first batch is decoded and perceived: :func:`prepare_fit`)."""
        return _load_face(*self.face_files)

    @property
    def outputs(self) -> EncoderOutputs:
        """What the encoders' outputs will be: not run, demo weights or real ones."""
        if self.encoders is None:
            return "none"
        return "demo" if self.encoders.is_demo else "real"


@functools.lru_cache(maxsize=2)
def _load_models(
    paths: tuple[tuple[str, Path], ...], encoder: EncoderConfig, threads: int, plan: PrecisionPlan | None
) -> LoadedModels:
    """Perception gets the producer's share of ``threads``, the encoders the consumer's (overlap)."""
    p = dict(paths)
    split = thread_budget.split_for_overlap(thread_budget.ThreadBudget(intra_op=threads))
    if encoder.threads is None:
        encoder = replace(encoder, threads=split.consumer)
    encoders = None
    if "encoder_coarse" in p:
        encoders = EmocaEncoders(p["encoder_coarse"], p["encoder_expression"], encoder, plan)
    return LoadedModels(
        perception=PerceptionModels.from_paths(p, split.producer),
        encoders=encoders,
        face_files=(p["face_model"], p["mediapipe_embedding"]),
    )


@functools.lru_cache(maxsize=2)
def _load_face(face_model: Path, embedding: Path) -> FaceAssets:
    return load_face_assets(face_model, embedding)


def prepare_fit(models: LoadedModels, landmark_fit: bool) -> None:
    """What the whole-clip fit needs and no frame does, made ahead (loaded once per process): the face
    model, and for the landmark fit its landmark bases and their groupings (``shared_landmark_bases``).
    The bases are made outside the fit's ``single_thread_blas``: ``landmark_bases`` calls no BLAS
    (``np.einsum`` without ``optimize``), so they do not depend on the thread budget (tested)."""
    face = models.face
    if landmark_fit:
        shared_landmark_bases(face.data, face.embedding, CODE_WIDTHS["shape"], CODE_WIDTHS["expression"])


_MODEL_ASSETS = (
    "face_detector_full",
    "face_detector_short",
    "face_mesh",
    "iris",
    "encoder_coarse",
    "encoder_expression",
    "face_model",
    "mediapipe_embedding",
)


def loaded_models(
    assets: AssetSet, encoders: bool, encoder: EncoderConfig, plan: PrecisionPlan | None = None
) -> LoadedModels:
    """The models of ``assets``, cached per process by file paths, encoder config and thread budget
    (without the encoders when ``encoders`` is False: their files are not even looked up); ``plan``:
    the encoders' resolved precision (None: resolved when they load)."""
    ids = tuple(k for k in _MODEL_ASSETS if encoders or k not in ENCODER_ASSETS)
    paths = tuple((k, assets.path(k)) for k in ids)
    return _load_models(paths, encoder, thread_budget.current().intra_op, plan)


@dataclass(frozen=True)
class FrameLoopConfig:
    """The frame loop's part of ``TrackConfig`` (batch size, decode, perception, crop, min_face_frames,
    the shot config of the tracker resets at likely cuts)."""

    batch_size: int
    decode: DecodeConfig
    perception: PerceptionConfig
    crop: CropConfig
    min_face_frames: int
    #: reset the tracker at a likely cut (:class:`hdtf3d.quality.shots.CutWatch`); None: never
    cut_watch: ShotConfig | None = None


@dataclass(frozen=True)
class MeasuredFrames:
    """The clip's measurements; ``truncated`` why the source ended early (or None); decode counts; the
    frames' image signatures (N, :data:`hdtf3d.quality.shots.SIGNATURE_SIZE`) float32 for the shot cuts."""

    clip: ClipMeasurements
    truncated: str | None
    decode_stats: DecodeStats
    signatures: np.ndarray


def measure_frames(
    video: Path,
    start_s: float | None,
    end_s: float | None,
    config: FrameLoopConfig,
    models: LoadedModels,
    timer: StageTimer,
    progress: ProgressFn | None = None,
    meanwhile: Callable[[], object] | None = None,
) -> MeasuredFrames:
    """Run the frame stages over ``[start_s, end_s)`` of ``video``; ``progress(n)`` after every batch;
    ``meanwhile()`` once while the first batch is decoded and perceived (e.g. :func:`prepare_fit`).
    Raises MediaError when no frame decodes, NoFaceError with fewer than ``min_face_frames`` faces."""
    tracker = FaceTracker(models.perception, config.perception)  # fresh tracking state per clip
    meas = MeasurementsBuilder()
    truncated: str | None = None
    decode_stats = DecodeStats()
    ahead = StageTimer()  # the producer thread's own timer (merged below)
    signatures: list[np.ndarray] = []  # (B, SIGNATURE_SIZE) per batch, in decode order
    watch = CutWatch(config.cut_watch) if config.cut_watch is not None else None

    def perceived() -> Iterator[tuple[FrameBatch, FaceTrack, EncoderCrops | None]]:
        batches = iter_frame_batches(
            video, config.batch_size, start_s, end_s, config=config.decode, stats=decode_stats
        )
        while True:
            with ahead("decode"):
                batch = next(batches, None)
            if batch is None:
                return
            with ahead("shots"):
                signatures.append(frame_signature(batch.images))
                resets = watch.update(signatures[-1]) if watch is not None else []
            with ahead("perception"):
                track = _track(tracker, batch, resets)
            crops = None
            if models.encoders is not None:
                with ahead("crop"):
                    crops = make_encoder_crops(batch, track, config.crop)
            yield batch, track, crops

    try:  # decode + perception of batch k+1 run in a second thread while batch k is encoded
        for batch, track, crops in thread_budget.prefetch(perceived(), depth=1, meanwhile=meanwhile):
            codes = None
            if models.encoders is not None and crops is not None:
                with timer("encode"):
                    codes = models.encoders.run(crops)
            meas.append(batch, track, crops, codes)
            if progress is not None:
                progress(len(batch))
    except TruncatedMediaError as err:
        truncated = str(err)
    for stage, seconds in ahead.seconds.items():
        timer.seconds[stage] = timer.seconds.get(stage, 0.0) + seconds
    if meas.num_frames == 0:
        raise MediaError(video, f"no frames decoded in the requested interval ({truncated or 'empty'})")
    clip = meas.finish()
    if int(clip.face_found.sum()) < config.min_face_frames:
        note = rejection_note(clip.face_found, clip.implausible_reason)
        raise NoFaceError(video, f"no face tracked in any of {clip.num_frames} frames{note}")
    sig = np.concatenate(signatures)[: clip.num_frames] if signatures else np.zeros((0, SIGNATURE_SIZE))
    return MeasuredFrames(clip, truncated, decode_stats, sig.astype(np.float32))


def _track(tracker: FaceTracker, batch: FrameBatch, resets: list[int]) -> FaceTrack:
    """``tracker.run(batch)``, the tracker reset right before each frame index in ``resets`` (a likely
    cut: the new shot's face is detected, not tracked on from the old one's landmarks)."""
    if not resets:
        return tracker.run(batch)
    parts = []
    edges = [0, *(i for i in resets if i > 0), len(batch)]
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        if lo in resets:
            tracker.reset()
        part = FrameBatch(batch.images[lo:hi], batch.timestamps_s[lo:hi], batch.frame_indices[lo:hi])
        parts.append(tracker.run(part))
    joined: dict[str, Any] = {}
    for f in fields(FaceTrack):
        values = [getattr(p, f.name) for p in parts]
        joined[f.name] = None if any(v is None for v in values) else np.concatenate(values)
    return FaceTrack(**joined)

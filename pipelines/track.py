"""One clip: decode -> detect -> landmarks -> crop -> encode -> fit camera -> smooth -> shard (+ wav).

Decode + perception + crop of batch k+1 run in a second thread while the encoders work on batch k
(``hdtf3d.threads.prefetch``, one batch ahead; the thread budget is split by
``hdtf3d.threads.split_for_overlap``); results do not depend on the overlap.
Only this module wires stages together and touches files; every stage is a pure function or a small
class holding its loaded models. Per-frame work flows in batches; only per-frame measurements (478
landmarks, encoder outputs, crop affine: ~20 KB per frame with the fit's temporaries, never pixels) are
kept for the whole clip, because the camera fit's shared focal length and the RTS smoother need the
whole sequence.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import hdtf3d
from hdtf3d.assets.registry import AssetSet
from hdtf3d.clip_ids import check_clip_id
from hdtf3d.encoders.choice import ENCODER_ASSETS
from hdtf3d.encoders.runtime import EncoderConfig, PrecisionPlan, plan_precision
from hdtf3d.errors import NoFaceError
from hdtf3d.fitting.clip_measurements import ClipMeasurements
from hdtf3d.fitting.clip_stage import ClipFitConfig, fit_clip
from hdtf3d.fitting.clip_tail import FittedClip
from hdtf3d.fitting.config import CameraConfig, ExpressionFitConfig, IdentityConfig, KalmanGroupConfig
from hdtf3d.fitting.kalman import default_group_configs
from hdtf3d.json_values import json_ready
from hdtf3d.media.audio import Audio, fit_to_duration, load_audio, wav_bytes
from hdtf3d.media.decode import DecodeConfig, VideoInfo, probe_video
from hdtf3d.perception.crop import CropConfig
from hdtf3d.perception.tracker import PerceptionConfig
from hdtf3d.quality.av_offset import AvOffsetConfig
from hdtf3d.quality.segments import SegmentConfig, Segments, segment_clip
from hdtf3d.shards.config_hash import config_hash_of
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import frames_duration
from hdtf3d.shards.publish import PublishedHook, publish_clip
from hdtf3d.shards.schema import load_schema
from hdtf3d.stage_timer import StageTimer, enter
from pipelines.dataset_plan import ClipSpec
from pipelines.shard_out import write_clip_shard
from pipelines.track_footer import (
    AvOffsetSkipped,
    act_on_av_offset,
    footer_metadata,
    input_problems,
    measure_av_offset,
)
from pipelines.track_frames import (
    FrameLoopConfig,
    LoadedModels,
    MeasuredFrames,
    ProgressFn,
    loaded_models,
    measure_frames,
    prepare_fit,
)
from pipelines.track_shots import Shot, shot_audio, shot_columns, shot_measurements, shot_stats, shots_of


@dataclass(frozen=True)
class TrackConfig:
    """Every stage's configuration; hashed into each shard so resume knows when a shard is stale."""

    batch_size: int = 32  #: frames per batch through perception and the encoders
    decode: DecodeConfig = field(default_factory=DecodeConfig)  #: decoder threads, truncation tolerance
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    crop: CropConfig = field(default_factory=CropConfig)
    encoder_session: EncoderConfig = field(default_factory=EncoderConfig)  #: device, precision, threads
    camera: CameraConfig = field(default_factory=CameraConfig)
    identity: IdentityConfig = field(default_factory=IdentityConfig)  #: clip shape / albedo / light medians
    smoothing: dict[str, KalmanGroupConfig] = field(default_factory=default_group_configs)
    #: psi / jaw / eyes / clip shape fitted to the landmarks (CLI --expression-fit)
    expression_fit: ExpressionFitConfig = field(default_factory=ExpressionFitConfig)
    min_face_frames: int = 1  #: fewer tracked frames than this -> NoFaceError (no shard is written)
    keep_expression_coarse: bool = True  #: also store E_c's expression (column expression_coarse)
    #: run the EMOCA encoders; False = landmarks-only: no encoder session is loaded, the encoder columns
    #: are null and psi/jaw/eyes/shape come from the landmark fit alone (needs expression_fit.enabled)
    encoders: bool = True
    av_offset: AvOffsetConfig = field(default_factory=AvOffsetConfig)  #: audio-video offset measure
    #: shot cuts and identity switches: where the interval is split into clips <clip>_s<k>
    segments: SegmentConfig = field(default_factory=SegmentConfig)

    def frame_loop(self) -> FrameLoopConfig:
        """The frame loop's part of this config."""
        watch = self.segments.shots if self.segments.enabled and self.segments.redetect else None
        return FrameLoopConfig(self.batch_size, self.decode, self.perception, self.crop, self.min_face_frames,
                               watch)  # fmt: skip

    def clip_fit(self) -> ClipFitConfig:
        """The whole-clip stage's part of this config."""
        return ClipFitConfig(camera=self.camera, smoothing=self.smoothing, expression_fit=self.expression_fit,
                             min_presence=self.perception.min_presence, identity=self.identity)  # fmt: skip


@dataclass(frozen=True)
class TrackResult:
    """Summary of one tracked clip (what `hdtf3d track` prints and the dataset ledger records)."""

    clip_id: str
    shard_path: Path
    wav_path: Path | None
    num_frames: int
    face_ratio: float
    residual_median_px: float
    residual_p95_px: float
    jitter_raw: float
    jitter_smoothed: float
    wall_s: float
    fps: float
    demo_assets: bool
    config_hash: str
    duration_s: float
    truncated: str | None = None  #: why the clip is incomplete (source cut short, packets skipped) or None
    warnings: list[str] = field(default_factory=list)  #: what the CLI prints on stderr (partial input...)
    encoder_runtime: str = ""  #: precision, runtime and version the encoders ran with
    jitter_source: str = ""  #: what jitter_raw measures (stats.jitter_source): fit or encoder, unsmoothed
    #: wall time per stage; decode/perception/crop run in a second thread while encode runs, so the
    #: stages' sum can exceed wall_s
    stage_seconds: dict[str, float] = field(default_factory=dict)
    shot: dict[str, Any] = field(default_factory=dict)  #: footer ``stats.shots`` of this clip
    #: every clip published from the interval, in order, when it was split at cuts (else empty); the
    #: TrackResult itself is the first of them
    shots: list[TrackResult] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """Strict-JSON dict (a value not measured, NaN, is null)."""
        out = json_ready(asdict(replace(self, shots=[])))
        out["shard_path"] = str(self.shard_path)
        out["wav_path"] = str(self.wav_path) if self.wav_path else None
        out["shots"] = [s.to_json() for s in self.shots]
        return out


def used_assets(config: TrackConfig, assets: AssetSet) -> AssetSet:
    """The assets a run of ``config`` uses: ``assets`` without the encoders when ``config.encoders`` is
    False (landmarks only), so nothing looks up, opens, hashes or records encoder files (they may be
    absent); the config hash and the shard's ``assets`` metadata then describe only what was used."""
    if config.encoders:
        return assets
    return AssetSet(
        {k: e for k, e in assets.entries.items() if k not in ENCODER_ASSETS},
        {k: p for k, p in assets.problems.items() if k not in ENCODER_ASSETS},
    )


def encoder_plan(config: TrackConfig, assets: AssetSet) -> PrecisionPlan:
    """The encoders' resolved precision/runtime for ``config`` (auto measures parity once, cached)."""
    coarse, expression = assets.path("encoder_coarse"), assets.path("encoder_expression")
    return plan_precision(config.encoder_session, coarse, expression)


def resolved_config(config: TrackConfig, assets: AssetSet, plan: PrecisionPlan | None = None) -> TrackConfig:
    """``config`` with ``encoder_session.precision`` resolved (``plan``'s, else ``encoder_plan``'s; auto ->
    what this machine runs: fp32, bf16, ...);
    what the shard's ``config`` and ``config_hash`` record (the request is in ``encoder_runtime``).
    With the encoders off the encoder settings are recorded as the defaults with precision "off" (no
    encoder file is touched and encoder flags do not change the hash)."""
    if not config.encoders:
        return replace(config, encoder_session=EncoderConfig(precision="off"))
    precision = (plan or encoder_plan(config, assets)).precision
    return replace(config, encoder_session=replace(config.encoder_session, precision=precision))


def precision_plan(config: TrackConfig, assets: AssetSet) -> PrecisionPlan | None:
    """A run's one precision decision (None with the encoders off): ``track_clip`` makes it for its clip;
    a dataset run's parent makes it once, hashes with it and hands it to every clip (``plan``)."""
    return encoder_plan(config, assets) if config.encoders else None


def config_hash(config: TrackConfig, assets: AssetSet, plan: PrecisionPlan | None = None) -> str:
    """sha256 over the config with the precision resolved (``plan``'s, else resolved here:
    ``resolved_config``), the asset checksums, the schema version and the hdtf3d version
    (:func:`hdtf3d.shards.config_hash.config_hash_of`, which ``hdtf3d migrate`` uses too, on the footer's
    ``config``: the resolved one)."""
    assets = used_assets(config, assets)
    return _hash_resolved(resolved_config(config, assets, plan), assets)


def _hash_resolved(resolved: TrackConfig, assets: AssetSet) -> str:
    """``config_hash`` of an already resolved config (``assets``: those it uses)."""
    shas = {k: v["sha256"] for k, v in assets.describe().items()}
    return config_hash_of(asdict(resolved), shas, load_schema().version, hdtf3d.__version__)


def track_clip(
    spec: ClipSpec,
    out_dir: Path,
    config: TrackConfig,
    assets: AssetSet,
    progress: ProgressFn | None = None,
    on_stage: Callable[[str], None] | None = None,
    on_published: PublishedHook | None = None,
    plan: PrecisionPlan | None = None,
    probed: VideoInfo | None = None,
) -> TrackResult:
    """Track one clip and write ``frames/<clip_id>.parquet`` (+ ``audio/<clip_id>.wav``) atomically into the
    dataset folder ``out_dir`` (paths from :class:`hdtf3d.shards.layout.ShardLayout`). An interval with
    shot cuts or identity switches (:mod:`hdtf3d.quality.segments`) is published as one clip per segment,
    ``<clip_id>_s<k>`` (:mod:`pipelines.track_shots`), each fitted on its own; the result is the first
    one's, with all of them in ``shots``.

    ``progress(n)`` is called with the number of frames finished after every batch, ``on_stage(name)``
    when a stage after the frame loop starts (fit, smooth, write). Raises MediaError for
    undecodable input and NoFaceError when no face is tracked; in both cases nothing is written.
    The manifest is not touched: ``on_published(clip_id, entry)`` gets each published clip's checked
    manifest entry right after its files are moved into place, in the same block a SIGINT/SIGTERM cannot
    cut short (:func:`hdtf3d.shards.publish.publish_clip`), and the caller (CLI or dataset worker)
    records it: the one manifest/card write per published clip. ``plan``: the encoders' precision as the
    caller decided it (:func:`precision_plan`; the dataset run's parent), else decided here. ``probed``:
    the caller's ``probe_video`` of ``spec.video`` (the CLI probes before loading anything), else probed here.
    """
    t0 = time.perf_counter()
    if not config.encoders and not config.expression_fit.enabled:
        raise ValueError("with the encoders off the landmark fit must be on (nothing else gives psi)")
    assets = used_assets(config, assets)  # landmarks only: the encoder files are never looked up
    video = Path(spec.video)
    # the one clip-id check of a run (CLI and dataset alike): the file stem may need renaming
    stem_hint = "rename the video or give it another id" if spec.clip_id == video.stem else ""
    check_clip_id(spec.clip_id, video, stem_hint)
    enter("probe")  # stages before the timed ones, for the dataset run's crash records
    info = probed if probed is not None and probed.path == video else probe_video(video)
    layout = ShardLayout.for_writing(out_dir, create=False)  # a v1 folder fails here; publish creates folders
    # the precision is decided once here: the hash, the footer's config and the encoder sessions use it
    plan = (plan or precision_plan(config, assets)) if config.encoders else None
    resolved = resolved_config(config, assets, plan)
    chash = _hash_resolved(resolved, assets)
    enter("load")
    models = loaded_models(assets, config.encoders, config.encoder_session, plan)
    timer = StageTimer()
    fit_ahead = functools.partial(prepare_fit, models, config.expression_fit.enabled)  # while frame 1 decodes
    frames = measure_frames(video, spec.start_s, spec.end_s, config.frame_loop(), models, timer, progress,
                            fit_ahead)  # fmt: skip
    clip, truncated, decode_stats = frames.clip, frames.truncated, frames.decode_stats
    timer.on_stage = on_stage  # the stages after the frame loop are named to the caller
    with timer("shots"):  # cuts and identity switches: neither the smoother nor the clip shape spans one
        segments = segment_clip(frames.signatures, clip.landmarks_px, clip.face_found, config.segments)
        shots = shots_of(spec.clip_id, segments, clip.face_found, config.min_face_frames)
    if not shots:
        raise NoFaceError(video, f"no shot with {max(1, config.min_face_frames)} frames with a face")
    for shot in shots:
        check_clip_id(shot.clip_id, video, stem_hint)
    with timer("audio"):
        audio, audio_fit, _ = _clip_audio(video, spec, truncated is not None, clip, info.fps)
    problems = input_problems(truncated, decode_stats, audio, audio_fit)
    run = _Run(spec, video, info, frames, audio, audio_fit, assets, resolved, chash, models, timer, segments,
               shots, problems, layout)  # fmt: skip
    fitted, skipped = _fit_shots(run, shots, config)  # all fitted before any is published
    results = [_publish_shot(run, out_dir, part, on_published) for part in fitted]
    results = [replace(r, warnings=r.warnings + skipped) for r in results]
    wall = time.perf_counter() - t0
    results = [replace(r, wall_s=wall, fps=clip.num_frames / wall if wall > 0 else float("nan"),
                       stage_seconds=dict(timer.seconds)) for r in results]  # fmt: skip
    return replace(results[0], shots=results if len(results) > 1 else [])


@dataclass(frozen=True)
class _Run:
    """What every shot of one tracked interval shares."""

    spec: ClipSpec
    video: Path
    info: VideoInfo
    frames: MeasuredFrames
    audio: Audio | None
    audio_fit: dict[str, int]
    assets: AssetSet
    resolved: TrackConfig
    chash: str
    models: LoadedModels
    timer: StageTimer
    segments: Segments
    shots: list[Shot]
    problems: list[str]
    layout: ShardLayout


@dataclass(frozen=True)
class _FittedShot:
    shot: Shot
    meas: ClipMeasurements
    fitted: FittedClip
    audio: Audio | None
    metadata: dict[str, Any]


def _fit_shots(run: _Run, shots: list[Shot], config: TrackConfig) -> tuple[list[_FittedShot], list[str]]:
    """Every shot fitted (:func:`_fit_shot`), less those ``--av-offset-action skip`` leaves out (one
    warning line each; when that is every shot, its AvOffsetSkipped is raised: nothing is published);
    each footer's ``stats.shots.clips`` then lists the clips that are published."""
    fitted, skipped, errors = [], [], []
    for shot in shots:
        try:
            fitted.append(_fit_shot(run, shot, config))
        except AvOffsetSkipped as err:
            errors.append(err)
            skipped.append(f"{run.video}: warning: shot {shot.clip_id} {err.reason}")
    if not fitted:
        raise errors[0]
    for part in fitted:
        part.metadata["stats"]["shots"]["clips"] = [p.shot.clip_id for p in fitted]
    return fitted, skipped


def _fit_shot(run: _Run, shot: Shot, config: TrackConfig) -> _FittedShot:
    """One shot's whole-clip stage, audio slice, audio-video offset and footer metadata."""
    info, models, timer = run.info, run.models, run.timer
    clip = run.frames.clip
    meas = shot_measurements(clip, shot)
    fitted = fit_clip(meas, (info.width, info.height), models.face, config.clip_fit(), models.outputs, timer)
    audio = shot_audio(run.audio, clip, shot, info.fps)
    with timer("sync"):
        offset = measure_av_offset(meas, audio, info.fps, config.av_offset)
        audio, offset_json = act_on_av_offset(run.video, offset, audio, config.av_offset)
    wav_path = run.layout.wav(shot.clip_id) if audio is not None else None
    encoder_runtime = models.encoders.plan.describe() if models.encoders is not None else None
    spec, frames = replace(run.spec, clip_id=shot.clip_id), replace(run.frames, clip=meas)
    metadata = footer_metadata(spec, run.video, info, frames, audio, run.audio_fit, wav_path, run.assets,
                               run.resolved, run.chash, encoder_runtime, fitted)  # fmt: skip
    metadata["stats"]["av_offset"] = offset_json
    metadata["stats"]["shots"] = shot_stats(run.spec.clip_id, run.segments, shot, run.shots, clip.timestamp_s)
    return _FittedShot(shot, meas, fitted, audio, metadata)


def _publish_shot(run: _Run, out_dir: Path, part: _FittedShot,
                  on_published: PublishedHook | None) -> TrackResult:
    """Write and publish one fitted shot; its TrackResult (wall time and stage seconds set by the caller)."""
    cid, meas, fitted, audio = part.shot.clip_id, part.meas, part.fitted, part.audio
    size = (run.info.width, run.info.height)
    extra = shot_columns(part.shot, meas.num_frames)
    with run.timer("write"):
        wav = wav_bytes(audio.samples, audio.sample_rate) if audio is not None else None
        publish_clip(out_dir, cid, wav, lambda path: write_clip_shard(
            path, cid, meas, fitted, size, part.metadata, extra
        ), after=on_published)  # fmt: skip
    encoders = run.models.encoders
    return TrackResult(
        clip_id=cid,
        shard_path=run.layout.shard(cid),
        wav_path=run.layout.wav(cid) if audio is not None else None,
        num_frames=meas.num_frames,
        face_ratio=float(meas.face_found.mean()),
        residual_median_px=fitted.stats["residual_median_px"],
        residual_p95_px=fitted.stats["residual_p95_px"],
        jitter_raw=fitted.stats["jitter_raw"],
        jitter_smoothed=fitted.stats["jitter_smoothed"],
        jitter_source=fitted.stats["jitter_source"],
        wall_s=0.0,
        fps=float("nan"),
        demo_assets=bool(run.assets.any_demo),
        config_hash=run.chash,
        duration_s=frames_duration(float(meas.timestamp_s[-1]), run.info.fps) if run.info.fps > 0 else 0.0,
        truncated="; ".join(run.problems) or None,
        warnings=[f"{run.video}: warning: {p}" for p in run.problems],
        encoder_runtime=encoders.plan.label if encoders is not None else "off (landmarks only)",
        shot=part.metadata["stats"]["shots"],
    )


def _clip_audio(
    video: Path, spec: ClipSpec, truncated: bool, clip: ClipMeasurements, fps: float
) -> tuple[Audio | None, dict[str, int], float]:
    """The clip's audio fitted to its frames (last timestamp + 1 / fps): the audio (None: no audio
    track), what was trimmed / padded (metadata ``audio``), and the frames' duration in seconds."""
    audio = load_audio(video, spec.start_s, spec.end_s, allow_truncated=truncated)
    frames_s = frames_duration(float(clip.timestamp_s[-1]), fps) if fps > 0 else 0.0
    audio_fit: dict[str, int] = {}
    if audio is not None:
        audio, audio_fit = fit_to_duration(audio, frames_s)
    return audio, audio_fit, frames_s

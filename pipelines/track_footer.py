"""The footer of a tracked clip: its ``hdtf3d`` metadata, its audio-video offset (measured, then acted on),
and what is missing or made up in it (lines for stderr and the ledger)."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import hdtf3d
from hdtf3d.assets.registry import AssetSet
from hdtf3d.checksums import sha256_file
from hdtf3d.encoders.choice import demo_warning
from hdtf3d.errors import MediaError
from hdtf3d.fitting.clip_measurements import ClipMeasurements
from hdtf3d.fitting.clip_tail import FittedClip
from hdtf3d.json_values import json_ready
from hdtf3d.media.audio import Audio
from hdtf3d.media.decode import DecodeStats, VideoInfo
from hdtf3d.quality.av_offset import AvOffset, AvOffsetConfig, decide, estimate_av_offset, shift_audio
from pipelines.dataset_plan import ClipSpec
from pipelines.track_frames import MeasuredFrames


def footer_metadata(
    spec: ClipSpec,
    video: Path,
    info: VideoInfo,
    frames: MeasuredFrames,
    audio: Audio | None,
    audio_fit: dict[str, int],
    wav_path: Path | None,
    assets: AssetSet,
    config: Any,
    chash: str,
    encoder_runtime: dict[str, Any] | None,
    fitted: FittedClip,
) -> dict[str, Any]:
    """The shard footer's ``hdtf3d`` metadata (schemas/frame.v2.json ``file_metadata``); ``config`` is the
    resolved ``pipelines.track.TrackConfig`` (``resolved_config``), as hashed into ``chash``."""
    metadata = {
        "clip_id": spec.clip_id,
        "hdtf3d_version": hdtf3d.__version__,
        "source": {
            "path": str(video),
            "sha256": sha256_file(video),
            "size_bytes": video.stat().st_size,
            "start_s": spec.start_s,
            "end_s": spec.end_s,
            "codec": info.codec,
            "rotation_deg": info.rotation_deg,
            **({"truncated": frames.truncated} if frames.truncated else {}),
            "decode": {
                "skipped_video_packets": frames.decode_stats.skipped_packets,
                "skipped_audio_packets": audio.skipped_packets if audio is not None else 0,
            },
            **spec.extra,
        },
        "fps": float(info.fps),
        "width": int(info.width),
        "height": int(info.height),
        "num_frames": frames.clip.num_frames,
        "assets": assets.describe(),
        "demo_assets": bool(assets.any_demo),
        "config_hash": chash,
        "config": json.loads(json.dumps(asdict(config), default=str)),
        "encoder_runtime": encoder_runtime,
        "identity": fitted.identity,
        "expression_fit": fitted.fit_info,
        "encoders": "on" if config.encoders else "off",
        "audio": {
            "present": audio is not None,
            "file": wav_path.name if wav_path else None,
            "sample_rate": audio.sample_rate if audio is not None else None,
            "num_samples": int(audio.samples.shape[0]) if audio is not None else 0,
            **audio_fit,
        },
        "stats": json_ready(fitted.stats),
    }
    if assets.any_demo:
        metadata["demo_warning"] = demo_warning(config.encoders)
    return metadata


def measure_av_offset(clip: ClipMeasurements, audio: Audio | None, fps: float,
                      config: AvOffsetConfig) -> AvOffset:
    """The clip's audio-video offset from its detected lips and its (fitted-to-frames) audio, or why
    it is not measured (footer ``stats.av_offset``; docs/in-the-wild.md)."""
    if audio is None:
        return AvOffset(None, None, None, None, fps, "no audio track")
    return estimate_av_offset(clip.landmarks_px, clip.face_found, audio.samples, audio.sample_rate,
                              clip.timestamp_s, fps, config)


class AvOffsetSkipped(MediaError):
    """A clip (or one shot of it) left unpublished by ``--av-offset-action skip`` (exit 3 when nothing of
    the interval is published)."""


def act_on_av_offset(video: Path, offset: AvOffset, audio: Audio | None, config: AvOffsetConfig
                     ) -> tuple[Audio | None, dict[str, Any]]:
    """Flag, skip (:class:`AvOffsetSkipped`: not published) or align the audio on the measured offset
    (``--max-av-offset``, ``--av-offset-action``, ``--av-align``); returns the audio to store and the footer's
    ``stats.av_offset`` (the measurement, then what was done with it)."""
    decision = decide(offset, config)
    if decision.skip:
        raise AvOffsetSkipped(video, f"audio-video offset {offset.offset_frames:+.2f} frames (confidence "
                              f"{offset.confidence:.2f}) is beyond --max-av-offset "
                              f"{config.max_offset_frames:g}: not published (--av-offset-action skip)")
    if decision.shift_s is not None and audio is not None:
        audio = replace(audio, samples=shift_audio(audio.samples, audio.sample_rate, decision.shift_s))
    return audio, {**offset.to_json(), **decision.to_json()}


def input_problems(truncated: str | None, stats: DecodeStats, audio: Audio | None,
                    audio_fit: dict[str, int]) -> list[str]:
    """What is missing or made up in the published clip (one line each), for stderr and the ledger."""
    problems = [truncated] if truncated else []
    if stats.skipped_packets:
        problems.append(f"decode {stats.summary()}; their frames are missing")
    if audio is not None and audio.skipped_packets:
        problems.append(f"skipped {audio.skipped_packets} undecodable audio packet(s); silence instead")
    padded = audio_fit.get("padded_samples", 0)
    if audio is not None and padded > audio.sample_rate // 10:
        gap = padded / audio.sample_rate
        problems.append(f"audio ends {gap:.2f} s before the frames; padded with silence")
    return problems

"""One tracked clip split at its cuts: a clip per shot (``<clip>_s<k>``), its measurements, wav and rows.

The frame loop measures the whole interval once; :func:`hdtf3d.quality.segments.segment_clip` finds the
shot cuts and identity switches; here the measurements and the audio are cut at the same frames, so that
the whole-clip stage (smoother, clip shape β, focal length) of each shot sees only that shot. A clip with
no cut keeps its own id and all its frames (shards as before, plus the schema-2.1 shot columns and
footer block). Shot ``k`` keeps the source's interval in its footer ``source`` (what resume compares) and
says where it lies in ``stats.shots``; its timestamps and wav start at its first frame.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from hdtf3d.fitting.clip_measurements import ClipMeasurements
from hdtf3d.media.audio import Audio, fit_to_duration
from hdtf3d.quality.segments import Segments
from hdtf3d.shards.manifest import frames_duration
from hdtf3d.types import FlameCodes

SHOT_SUFFIX = "_s"  #: shot k of clip c is published as c_s<k>


@dataclass(frozen=True)
class Shot:
    """One segment of a tracked clip, as the clip it is published as."""

    clip_id: str  #: the parent's id when there is no cut, else ``<parent>_s<index>``
    index: int  #: k: the segment's position in the parent (0, 1, ...)
    start: int  #: first frame in the parent
    stop: int  #: one past the last frame in the parent
    cut: str | None  #: what started this shot ("image", "face", "identity"); None for the first


def shots_of(clip_id: str, segments: Segments, face_found: np.ndarray, min_face_frames: int) -> list[Shot]:
    """The shots to publish: every segment with at least ``min_face_frames`` (and 1) frames with a face.
    face_found: (N,) bool over the parent's frames."""
    bounds = segments.bounds()
    sources = [None, *(c.source for c in segments.cuts)]
    out = []
    for k, ((start, stop), source) in enumerate(zip(bounds, sources, strict=True)):
        if int(np.count_nonzero(face_found[start:stop])) >= max(1, min_face_frames):
            cid = clip_id if len(bounds) == 1 else f"{clip_id}{SHOT_SUFFIX}{k}"
            out.append(Shot(cid, k, start, stop, source))
    return out


def shot_measurements(clip: ClipMeasurements, shot: Shot) -> ClipMeasurements:
    """The shot's frames of ``clip``, timestamps from the shot's first frame (arrays (n, ...))."""
    if shot.start == 0 and shot.stop == clip.num_frames:
        return clip
    part = slice(shot.start, shot.stop)
    codes = FlameCodes(**{f.name: getattr(clip.codes, f.name)[part] for f in fields(FlameCodes)})
    values = {f.name: getattr(clip, f.name)[part] for f in fields(ClipMeasurements) if f.name != "codes"}
    values["timestamp_s"] = values["timestamp_s"] - clip.timestamp_s[shot.start]
    return ClipMeasurements(codes=codes, **values)


def shot_audio(audio: Audio | None, clip: ClipMeasurements, shot: Shot, fps: float) -> Audio | None:
    """The shot's slice of the clip's audio (fitted to the clip's frames): from the shot's first frame's
    time, as long as the shot's frames (last timestamp + 1 / fps); None without audio."""
    if audio is None or (shot.start == 0 and shot.stop == clip.num_frames):
        return audio
    t0 = float(clip.timestamp_s[shot.start])
    duration = frames_duration(float(clip.timestamp_s[shot.stop - 1]) - t0, fps)
    first = int(round(t0 * audio.sample_rate))
    part = replace(audio, samples=audio.samples[first:])
    return fit_to_duration(part, duration)[0]


def shot_stats(parent_id: str, segments: Segments, shot: Shot, published: list[Shot],
               timestamp_s: np.ndarray) -> dict[str, Any]:
    """The footer's ``stats.shots`` of ``shot`` (schemas/frame.v2.json; timestamp_s: the parent's (N,))."""
    return {
        "of": parent_id,
        "index": shot.index,
        "segments": len(segments.cuts) + 1,
        "first_frame": shot.start,
        "num_frames": shot.stop - shot.start,
        "start_s": round(float(timestamp_s[shot.start]), 6),
        "cut": shot.cut,
        "cuts": [c.to_json() for c in segments.cuts],
        "clips": [s.clip_id for s in published],
    }


def shot_columns(shot: Shot, n: int) -> dict[str, np.ndarray]:
    """The per-row shot columns of a shot of ``n`` frames: ``shot_index`` (n,) int32 and ``shot_cut``
    (n,) bool (its first frame, when a cut or identity switch precedes it)."""
    cut = np.zeros(n, bool)
    cut[0] = shot.cut is not None
    return {"shot_index": np.full(n, shot.index, np.int32), "shot_cut": cut}

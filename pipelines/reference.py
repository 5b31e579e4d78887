"""`hdtf3d animate` inputs given as media: track a video or still image on the fly into a shard.

``--reference`` (identity, neck and eye poses) and ``--camera-from`` (head pose) take a shard, or a
video / image that is tracked here with the default track configuration into a temporary folder.
A reference video is tracked over its first seconds only (``animate --reference-seconds``, default
4: identity needs a few frames, not the whole clip); a camera video is tracked whole (its camera is
followed frame by frame).
A still image decodes as a one-frame video; it needs the tracker to accept one-frame clips.
"""

from __future__ import annotations

from pathlib import Path

from hdtf3d.assets.registry import AssetSet
from pipelines.track import ClipSpec, TrackConfig, track_clip


def shard_for(path: Path, role: str, assets: AssetSet, work_dir: Path, seconds: float | None = None) -> Path:
    """``path`` itself when it is a shard (.parquet), else the shard of tracking it into ``work_dir``.

    role names the clip id (``reference`` / ``camera``); seconds limits the tracked interval.
    Raises MediaError / NoFaceError like ``hdtf3d track`` (nothing is left behind but ``work_dir``).
    """
    if path.suffix.lower() == ".parquet":
        return path
    spec = ClipSpec(video=path, clip_id=role, end_s=seconds)
    result = track_clip(spec, work_dir / role, TrackConfig(), assets)
    return result.shard_path

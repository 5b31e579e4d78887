"""What is to be tracked: one clip (``ClipSpec``), and a dataset run's clips with what planning found
(``DatasetPlan``).

Its own module so that the run (``pipelines.dataset``), its resume checks (``dataset_resume``) and its
summary (``dataset_summary``) share these types without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class ClipSpec:
    """One clip to track (``hdtf3d track`` and every clip of a dataset run): the video file, the clip's
    id, an optional [start_s, end_s) interval, its speaker (the split's grouping key; "" when none)
    and caller metadata stored in the shard's ``source`` (e.g. the HDTF crop)."""

    clip_id: str
    video: Path
    start_s: float | None = None
    end_s: float | None = None
    speaker: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class DatasetPlan:
    """Clips to run plus what the planning found on the way (all listed in the summary)."""

    jobs: list[ClipSpec]  #: sorted by clip id
    missing_videos: list[str] = field(default_factory=list)  #: annotated, absent on disk
    unannotated: list[str] = field(default_factory=list)  #: input files no annotation refers to
    annotation_problems: list[str] = field(default_factory=list)  #: ``file:line: reason``

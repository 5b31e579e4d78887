"""What a dataset run is asked to do: the clips (``ClipJob``) and what planning found (``DatasetPlan``).

Its own module so that the run (``pipelines.dataset``), its resume checks (``dataset_resume``) and its
summary (``dataset_summary``) share these types without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class ClipJob:
    """One clip of the run (what a worker needs to build its ``ClipSpec``)."""

    clip_id: str
    video: Path
    start_s: float | None = None
    end_s: float | None = None
    speaker: str = ""  #: split grouping key
    extra: dict[str, Any] = field(default_factory=dict)  #: stored in the shard's source metadata


@dataclass
class DatasetPlan:
    """Clips to run plus what the planning found on the way (all listed in the summary)."""

    jobs: list[ClipJob]  #: sorted by clip id
    missing_videos: list[str] = field(default_factory=list)  #: annotated, absent on disk
    unannotated: list[str] = field(default_factory=list)  #: input files no annotation refers to
    annotation_problems: list[str] = field(default_factory=list)  #: ``file:line: reason``

"""Shot clip ids in a dataset run: a plan whose job ids clash with another job's shot ids is refused, and
the shot clips a failed job had published are removed (they have no manifest entry)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdtf3d.errors import HDTF3DError
from hdtf3d.shards.layout import ShardLayout
from pipelines.dataset import plan_dataset
from pipelines.dataset_shots import drop_partial


def test_a_job_named_like_another_jobs_shot_is_refused(tmp_path: Path) -> None:
    for name in ("talk.mp4", "talk_s1.mp4", "other_s2.mp4"):
        (tmp_path / name).write_bytes(b"\0")
    with pytest.raises(HDTF3DError, match="talk_s1.*shot 1 of clip 'talk'"):
        plan_dataset([tmp_path / "talk.mp4", tmp_path / "talk_s1.mp4"])
    plan = plan_dataset([tmp_path / "talk.mp4", tmp_path / "other_s2.mp4"])  # no job 'other': no clash
    assert [j.clip_id for j in plan.jobs] == ["other_s2", "talk"]


def test_a_failed_jobs_published_shots_are_removed_and_nothing_else(tmp_path: Path) -> None:
    layout = ShardLayout.of(tmp_path)
    layout.frames_dir.mkdir(parents=True)
    layout.audio_dir.mkdir(parents=True)
    ids = ("talk", "talk_s0", "talk_s1", "talkshow_s0", "other_s0")
    for clip_id in ids:
        layout.shard(clip_id).write_bytes(b"x")
        layout.wav(clip_id).write_bytes(b"x")
    drop_partial(layout, "talk", ["talk_s0", "talk_s1", "other_s0", "talkshow_s0"])  # as a worker says
    left = sorted(p.stem for p in layout.frames_dir.iterdir())
    assert left == ["other_s0", "talk", "talkshow_s0"]  # only talk's own shots went (talk: the caller's)
    assert sorted(p.stem for p in layout.audio_dir.iterdir()) == left

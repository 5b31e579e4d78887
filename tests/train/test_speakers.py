"""Speakers as data: ``dataset --speakers FILE`` and the exact-K speaker-disjoint split."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdtf3d.errors import HDTF3DError
from pipelines.dataset import DatasetPlan, choose_split, plan_dataset, with_speakers
from pipelines.split import speakers_from_file, split_by_speaker_count


def test_speakers_file_parses_header_comments_and_requires_every_clip(tmp_path: Path) -> None:
    f = tmp_path / "spk.csv"
    f.write_text("\ufeffclip,speaker\r\npcavs_00015, man_a  # studio\n\npcavs_00086,man_b\nextra,x\n")
    assert speakers_from_file(f, ["pcavs_00015", "pcavs_00086"]) == {"pcavs_00015": "man_a",
                                                                     "pcavs_00086": "man_b"}
    with pytest.raises(HDTF3DError, match="does not list 1 clip"):
        speakers_from_file(f, ["pcavs_00015", "vrt_2"])
    (tmp_path / "bad.csv").write_text("a,b,c\n")
    with pytest.raises(HDTF3DError, match="bad.csv:1"):
        speakers_from_file(tmp_path / "bad.csv", ["a"])


def test_speakers_file_overrides_the_clip_id_rule_and_drives_the_split(tmp_path: Path) -> None:
    ids = ["pcavs_00015", "pcavs_00086", "skyreels_2", "skyreels_5", "vrt_2", "vrt_5"]
    videos = tmp_path / "videos"
    videos.mkdir()
    for c in ids:  # planning looks at names only
        (videos / f"{c}.mp4").write_bytes(b"")
    plan = plan_dataset([str(videos)])
    assert len({j.speaker for j in plan.jobs}) == 3  # the HDTF rule merges pcavs_*, vrt_*, skyreels_*
    f = tmp_path / "spk.csv"
    f.write_text("".join(f"{c},{c}\n" for c in ids))
    plan = with_speakers(plan, f)
    assert [j.speaker for j in plan.jobs] == ids
    split = choose_split(plan, None, None, seed=3, split_test_speakers=2)
    assert split.info["method"] == "speaker_count" and len(split.info["test_speakers"]) == 2
    assert sorted(c for c, s in split.assignment.items() if s == "test") == split.info["test_speakers"]
    assert choose_split(plan, None, None, seed=3, split_test_speakers=2).assignment == split.assignment


def test_exact_k_speaker_split_keeps_speakers_whole_and_checks_k() -> None:
    speakers = {f"c{i}": f"s{i % 4}" for i in range(12)}
    split = split_by_speaker_count(speakers, 2, seed=0)
    test_spk = {speakers[c] for c, s in split.assignment.items() if s == "test"}
    train_spk = {speakers[c] for c, s in split.assignment.items() if s == "train"}
    assert len(test_spk) == 2 and not test_spk & train_spk and split.info["test_clips"] == 6
    assert split_by_speaker_count(speakers, 2, seed=1).info["seed"] == 1
    with pytest.raises(HDTF3DError, match="leaves no training speaker"):
        split_by_speaker_count(speakers, 4, seed=0)
    with pytest.raises(HDTF3DError, match="mutually exclusive"):
        choose_split(DatasetPlan(jobs=[]), 3, None, 0, split_test_speakers=2)

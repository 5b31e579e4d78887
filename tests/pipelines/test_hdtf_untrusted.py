"""HDTF annotation folders from elsewhere: names that cannot name a clip's files are problems, never
clips; annotation files are read bounded, never through a link out of the folder or as a FIFO."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hdtf3d.errors import HDTF3DError
from pipelines.hdtf import match_videos, parse_annotations
from tests.shards.hostile import SEEDS, Outside, hostile_names

#: families whose names are one whitespace-free token (annotation fields are split at white space)
FAMILIES = sorted(set(hostile_names(0, Path("/x"))) - {"newline", "leading_space", "dots_and_spaces",
                                                        "nul_byte", "empty"})  # fmt: skip


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("family", FAMILIES)
def test_hostile_video_names_are_problems(tmp_path: Path, family: str, seed: int) -> None:
    name = hostile_names(seed, tmp_path / "OUTSIDE")[family]
    assert name.split() == [name]
    folder = tmp_path / "ann"
    folder.mkdir()
    (folder / "RD_annotion_time.txt").write_text(f"{name}.mp4 00:00-00:02\nRadio1.mp4 00:00-00:02\n",
                                                 encoding="utf-8", errors="surrogateescape")  # fmt: skip
    parsed = parse_annotations(folder)
    assert list(parsed.videos) == ["RD_Radio1"]
    assert len(parsed.problems) == 1 and ":1: video name" in parsed.problems[0], parsed.problems
    assert "\n" not in parsed.problems[0]
    video = tmp_path / "Radio1.mp4"
    video.write_bytes(b"")
    assert [c.clip_id for c in match_videos(parsed, [video]).clips] == ["RD_Radio1_0"]


def test_annotation_files_are_not_read_through_links_or_fifos(tmp_path: Path) -> None:
    outside = Outside.plant(tmp_path)
    folder = tmp_path / "ann"
    folder.mkdir()
    (outside.folder / "RD_annotion_time.txt").write_text(f"{outside.secret}.mp4 00:00-00:02\n")
    os.symlink(outside.folder / "RD_annotion_time.txt", folder / "RD_annotion_time.txt")
    with pytest.raises(HDTF3DError, match="outside") as err:
        parse_annotations(folder)
    assert outside.secret not in str(err.value)
    (folder / "RD_annotion_time.txt").unlink()
    os.mkfifo(folder / "RD_annotion_time.txt")
    with pytest.raises(HDTF3DError, match="no HDTF annotation file"):  # a FIFO is not a file: never opened
        parse_annotations(folder)
    (folder / "RD_annotion_time.txt").unlink()
    (folder / "RD_annotion_time.txt").write_text("Radio1.mp4 00:00-00:02\n")
    os.mkfifo(folder / "RD_resolution.txt")
    assert list(parse_annotations(folder).videos) == ["RD_Radio1"]

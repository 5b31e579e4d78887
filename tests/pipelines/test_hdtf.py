"""HDTF annotation parsing (hand-written files with every quirk) and matching to files on disk."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdtf3d.errors import HDTF3DError
from hdtf3d.shards.manifest import speaker_of
from pipelines.hdtf import CropWH, hdtf_speaker, match_videos, parse_annotations, parse_interval, parse_time


def _write(folder: Path, name: str, text: str, crlf: bool = False, bom: bool = False) -> Path:
    data = text.replace("\n", "\r\n") if crlf else text
    path = folder / name
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + data.encode())
    return path


@pytest.fixture
def ann(tmp_path: Path) -> Path:
    folder = tmp_path / "HDTF_dataset"
    folder.mkdir()
    _write(folder, "RD_annotion_time.txt",
           "Radio11.mp4 00:30-01:00 01:30-02:30  \n\n"
           "Radio34.mp4\t00:02-00:30 00:40-00:50\n"
           "Radio9.mp4 00:30-01:3x\n"          # line 4: bad time
           "Radio8.mp4\n"                     # line 5: no interval
           "Radio7.mp4 01:00-00:30\n"          # line 6: empty interval
           "Radio11.mp4 00:00-00:10\n"         # line 7: duplicate
           "Long.mp4 1:00:05-1:02:10.5\n",
           crlf=True, bom=True)
    _write(folder, "RD_crop_wh.txt",
           "Radio11_0.mp4 412 599 0 599\nRadio11_1.mp4 557 478 0 478 \nRadio11_2.mp4 1 2 3 4\n"
           "Radio34_0.mp4 527 650\nNoSuch_0.mp4 1 2 3 4\nRadio34_1.mp4 a b c d\n", bom=True)
    _write(folder, "RD_crop_ratio.txt", "Radio11_0.mp4 1.2\r\nRadio11_1.mp4 0.9\r\nRadio34.mp4 1.0\r\n")
    _write(folder, "RD_resolution.txt", "Radio11.mp4 720\nRadio34.mp4 1080\n")
    _write(folder, "RD_video_url.txt", "Radio11 https://www.youtube.com/watch?v=abc\nGone https://x\n")
    _write(folder, "WDA_annotion_time.txt", "AmyKlobuchar0.mp4 00:10-00:20\nAmyKlobuchar1.mp4 00:35-02:45\n"
           "Radio34.mp4 00:01-00:02")  # no final newline; bare name shared with RD
    return folder


def test_time_formats() -> None:
    assert parse_time("00:30") == 30.0
    assert parse_time("1:02:03") == 3723.0
    assert parse_time("75:10") == 4510.0
    assert parse_interval("00:05-04:40") == (5.0, 280.0)
    for bad in ("1:60", "1:70:00", "ab", "00:30-", "00:10-00:10", "1-2-3"):
        with pytest.raises(ValueError):
            parse_interval(bad) if "-" in bad else parse_time(bad)


def test_parse_quirks_and_problems(ann: Path) -> None:
    parsed = parse_annotations(ann)
    rd11 = parsed.videos["RD_Radio11"]
    assert rd11.intervals == [(30.0, 60.0), (90.0, 150.0)]
    assert rd11.crops == {0: CropWH(412, 599, 0, 599), 1: CropWH(557, 478, 0, 478)}
    assert rd11.crop_ratios == {0: 1.2, 1: 0.9}
    assert rd11.resolution == 720 and rd11.url == "https://www.youtube.com/watch?v=abc"
    assert parsed.videos["RD_Radio34"].intervals == [(2.0, 30.0), (40.0, 50.0)]
    assert parsed.videos["RD_Long"].intervals == [(3605.0, 3730.5)]
    assert set(parsed.videos) == {"RD_Radio11", "RD_Radio34", "RD_Long", "WDA_AmyKlobuchar0",
                                  "WDA_AmyKlobuchar1", "WDA_Radio34"}
    where = {p.split(": ", 1)[0].rsplit("/", 1)[-1] for p in parsed.problems}
    assert where == {
        "RD_annotion_time.txt:4", "RD_annotion_time.txt:5", "RD_annotion_time.txt:6",
        "RD_annotion_time.txt:7", "RD_crop_wh.txt:3", "RD_crop_wh.txt:4", "RD_crop_wh.txt:5",
        "RD_crop_wh.txt:6", "RD_crop_ratio.txt:3",
    }
    assert all("\n" not in p for p in parsed.problems)
    assert any("duplicate" in p for p in parsed.problems)
    assert any("only 2 interval" in p for p in parsed.problems)


def test_missing_folder_or_files(tmp_path: Path) -> None:
    with pytest.raises(HDTF3DError):
        parse_annotations(tmp_path / "nope")
    with pytest.raises(HDTF3DError, match="no HDTF annotation file"):
        parse_annotations(tmp_path)


def test_match_prefixed_bare_precut_missing(ann: Path, tmp_path: Path) -> None:
    parsed = parse_annotations(ann)
    files = [tmp_path / "v" / n for n in ("RD_Radio11.mp4", "Radio34.mp4", "WDA_AmyKlobuchar1_000.mp4",
                                          "WDA_AmyKlobuchar0.mp4", "other.mp4")]
    match = match_videos(parsed, files)
    ids = [c.clip_id for c in match.clips]
    assert ids == ["RD_Radio11_0", "RD_Radio11_1", "WDA_AmyKlobuchar0_0", "WDA_AmyKlobuchar1_0"]
    first = match.clips[0]
    assert (first.video.name, first.start_s, first.end_s) == ("RD_Radio11.mp4", 30.0, 60.0)
    assert first.metadata["crop_wh"] == [412, 599, 0, 599] and first.metadata["crop_ratio"] == 1.2
    precut = match.clips[3]
    assert precut.start_s is None and precut.metadata["source"] == "precut"
    assert {c.speaker for c in match.clips[2:]} == {"WDA_AmyKlobuchar"}
    # Radio34.mp4 is annotated in RD and WDA: ambiguous, reported, used by neither.
    assert match.missing == ["RD_Long", "RD_Radio34", "WDA_Radio34"]
    assert [p.name for p in match.unannotated] == ["Radio34.mp4", "other.mp4"]
    assert len(match.problems) == 1 and "ambiguous" in match.problems[0]


def test_speaker_keys() -> None:
    assert hdtf_speaker("RD", "Radio11") == "RD_Radio11"
    assert hdtf_speaker("WRA", "KristiNoem2") == "WRA_KristiNoem"
    # the same key as the manifest's rule on the clip ids a dataset run produces
    assert speaker_of("WRA_KristiNoem2_0") == hdtf_speaker("WRA", "KristiNoem2")
    assert speaker_of("WDA_AmyKlobuchar1_000_0") == "WDA_AmyKlobuchar"
    assert speaker_of("RD_Radio34_000_0") == "RD_Radio34"

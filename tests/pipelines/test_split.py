"""Train/test split: seeded speaker-disjoint split, split files (text and JSON), speaker keys."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hdtf3d.errors import HDTF3DError
from hdtf3d.shards.manifest import speaker_of
from pipelines.split import no_split, split_by_speaker, split_from_file


def test_speaker_of() -> None:
    assert speaker_of("hdtf_RD_Radio34_000") == "hdtf_RD_Radio34"
    assert speaker_of("WDA_AmyKlobuchar1_000") == "WDA_AmyKlobuchar"
    assert speaker_of("WRA_KristiNoem2") == "WRA_KristiNoem"
    assert speaker_of("interview") == "interview"
    assert speaker_of("RD_Radio11_0") == "RD_Radio11"


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(1, 6), min_size=2, max_size=25), k=st.integers(1, 20),
       seed=st.integers(0, 2**31))
def test_speaker_split_disjoint_deterministic_near_k(sizes: list[int], k: int, seed: int) -> None:
    speakers = {f"s{i}_{j}": f"s{i}" for i, n in enumerate(sizes) for j in range(n)}
    if k >= len(speakers):
        with pytest.raises(HDTF3DError):
            split_by_speaker(speakers, k, seed)
        return
    try:
        res = split_by_speaker(speakers, k, seed)
    except HDTF3DError:  # every choice would swallow all clips (e.g. one huge speaker left)
        return
    assert res == split_by_speaker(dict(reversed(list(speakers.items()))), k, seed)
    sides: dict[str, set[str]] = {}
    for clip, side in res.assignment.items():
        sides.setdefault(speakers[clip], set()).add(side)
    assert all(len(s) == 1 for s in sides.values())  # one speaker never on both sides
    n_test = res.info["test_clips"]
    assert n_test >= 1 and res.info["train_clips"] >= 1
    assert abs(n_test - k) <= max(sizes)  # speaker granularity bounds the miss
    if all(n == 1 for n in sizes):
        assert n_test == k


def test_paper_like_split_counts() -> None:
    speakers = {f"v{i:03d}_{j}": f"v{i:03d}" for i in range(60) for j in range(1 + i % 4)}
    res = split_by_speaker(speakers, 9, seed=0)
    assert res.info["method"] == "speaker" and res.info["seed"] == 0
    assert res.info["test_clips"] == 9  # reachable: many 1- and 2-clip speakers
    assert res != split_by_speaker(speakers, 9, seed=1)


def test_split_errors() -> None:
    with pytest.raises(HDTF3DError):
        split_by_speaker({"a_0": "a", "a_1": "a"}, 1, 0)
    with pytest.raises(HDTF3DError):
        split_by_speaker({"a": "a", "b": "b"}, 0, 0)


def test_split_file_text_and_json(tmp_path: Path) -> None:
    text = tmp_path / "split.txt"
    text.write_bytes("\ufeffa train\r\n\r\nb test  # held out\r\nzz test\r\n".encode())
    res = split_from_file(text, ["b", "a"])
    assert res.assignment == {"a": "train", "b": "test"}
    assert res.info["method"] == "file" and res.info["unused_entries"] == 1
    js = tmp_path / "split.json"
    js.write_text(json.dumps({"train": ["a"], "test": ["b"]}))
    assert split_from_file(js, ["a", "b"]).assignment == res.assignment
    js.write_text(json.dumps({"a": "train", "b": "test"}))
    assert split_from_file(js, ["a", "b"]).assignment == res.assignment


@pytest.mark.parametrize("content", ["a train\nb valid\n", "a train\n", '{"a": "dev", "b": "test"}', "{oops"])
def test_split_file_errors(tmp_path: Path, content: str) -> None:
    path = tmp_path / "s.txt"
    path.write_text(content)
    with pytest.raises(HDTF3DError):
        split_from_file(path, ["a", "b"])


def test_no_split() -> None:
    res = no_split(["b", "a"])
    assert res.assignment == {"a": "train", "b": "train"} and res.info["method"] == "none"

"""INPUT expansion: files, folders (recursive), globs, list files; errors are usage errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdtf3d.errors import EXIT_USAGE, HDTF3DError
from pipelines.inputs import expand_inputs


def _touch(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")
    return path


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    for rel in ("a/one.mp4", "a/sub/two.MOV", "a/sub/notes.txt", "a/.hidden/three.mp4", "b/four.mkv",
                "b/five.webm", "c/readme.md"):
        _touch(tmp_path / rel)
    return tmp_path


def test_folder_recursive_skips_hidden_and_non_videos(tree: Path) -> None:
    got = expand_inputs([tree / "a"])
    assert [p.relative_to(tree).as_posix() for p in got] == ["a/one.mp4", "a/sub/two.MOV"]


def test_explicit_file_kept_whatever_its_content(tree: Path) -> None:
    odd = _touch(tree / "c" / "weird.bin")
    assert expand_inputs([odd]) == [odd]


def test_glob_and_dedupe_in_order(tree: Path) -> None:
    got = expand_inputs([str(tree / "b" / "*.webm"), tree / "b", str(tree / "**" / "one.mp4")])
    names = [p.name for p in got]
    assert names == ["five.webm", "four.mkv", "one.mp4"]


def test_list_file_relative_paths_comments_bom_crlf(tree: Path) -> None:
    lst = tree / "videos.txt"
    lst.write_bytes("\ufeffa/one.mp4  \r\n\r\n# a comment\r\nb/*.mkv # trailing\r\n  b  \r\n".encode())
    got = expand_inputs([lst])
    assert [p.relative_to(tree).as_posix() for p in got] == ["a/one.mp4", "b/four.mkv", "b/five.webm"]


@pytest.mark.parametrize("kind", ["missing", "empty_dir", "empty_glob", "empty_list", "nested_list", "none"])
def test_usage_errors(tree: Path, kind: str) -> None:
    (tree / "empty").mkdir()
    (tree / "empty.txt").write_text("# nothing\n\n")
    (tree / "nested.txt").write_text("empty.txt\n")
    args = {
        "missing": [tree / "nope.mp4"],
        "empty_dir": [tree / "empty"],
        "empty_glob": [str(tree / "*.avi")],
        "empty_list": [tree / "empty.txt"],
        "nested_list": [tree / "nested.txt"],
        "none": [],
    }[kind]
    with pytest.raises(HDTF3DError) as info:
        expand_inputs(args)
    assert info.value.exit_code == EXIT_USAGE
    assert "\n" not in str(info.value)

"""Version-2 folder: layout helpers, the dataset card, and the checks only v2 has (card, footer facts)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from hdtf3d.errors import ShardError
from hdtf3d.shards.card import UNSPLIT, render_card, split_files, write_card
from hdtf3d.shards.layout import ShardLayout, layout_of_shard, shard_paths, wav_for_shard
from hdtf3d.shards.manifest import MANIFEST_NAME, dump_manifest, load_manifest
from hdtf3d.shards.validate import validate_dir


def problems(directory: Path) -> list[str]:
    return [str(p) for p in validate_dir(directory).problems]


def test_layout_paths(v2_dir: Path, v1_dir: Path) -> None:
    v2, v1 = ShardLayout.of(v2_dir), ShardLayout.of(v1_dir)
    assert (v2.version, v1.version) == (2, 1)
    assert v2.shard("c") == v2_dir / "frames" / "c.parquet" and v2.wav("c") == v2_dir / "audio" / "c.wav"
    assert v1.shard("c") == v1_dir / "c.parquet" and v1.wav("c") == v1_dir / "c.wav"
    assert shard_paths(v2_dir, "c") == (v2.shard("c"), v2.wav("c"))
    assert v2.clip_ids() == v1.clip_ids() == ["clip_a", "clip_b"]
    assert layout_of_shard(v2.shard("clip_a")) == v2 and wav_for_shard(v1.shard("x")) == v1_dir / "x.wav"
    assert ShardLayout.of(v2_dir.parent / "new").version == 2  # a new folder is v2
    with pytest.raises(ShardError, match="hdtf3d migrate"):
        ShardLayout.for_writing(v1_dir)


def test_folder_reads_as_is_with_pyarrow(v2_dir: Path) -> None:
    table = pq.read_table(v2_dir / "frames")  # no glob, no option
    assert table.num_rows == 70
    assert ds.dataset(v2_dir / "frames").count_rows() == 70
    field = table.schema.field("landmarks_px")
    assert field.type.list_size == 478 and field.type.value_type.list_size == 2
    assert field.metadata[b"unit"] == b"px" and b"MediaPipe" in field.metadata[b"description"]


def test_card_splits_and_validate(v2_dir: Path) -> None:
    doc = load_manifest(v2_dir)
    card = (v2_dir / "README.md").read_text()
    assert card == render_card(doc)
    expected = {"train": ["frames/clip_a.parquet"], "test": ["frames/clip_b.parquet"]}
    assert split_files(doc["clips"]) == expected
    front = card.split("---\n")[1]
    assert '  - split: train\n    path:\n    - "frames/clip_a.parquet"\n' in front
    assert "| clip_a | train |" in card and "| `landmarks_px` | float32 | 478x2 | px |" in card
    assert "DEMO ASSETS" in card and "timestamp_s" in card
    doc["clips"]["clip_b"]["split"] = None
    assert split_files(doc["clips"])[UNSPLIT] == ["frames/clip_b.parquet"]


def test_stale_or_missing_card_is_a_problem(v2_dir: Path) -> None:
    (v2_dir / "README.md").write_text("# my notes\n")
    stale = "README.md: dataset card is out of date with _manifest.json (hdtf3d card DIR rewrites it)"
    assert problems(v2_dir) == [stale]
    write_card(v2_dir)
    assert validate_dir(v2_dir).ok
    (v2_dir / "README.md").unlink()
    assert problems(v2_dir) == ["README.md: missing dataset card (hdtf3d card DIR writes it)"]


def _edit_entry(directory: Path, clip: str, **changes: Any) -> None:
    doc = load_manifest(directory)
    doc["clips"][clip].update(changes)
    (directory / MANIFEST_NAME).write_bytes(dump_manifest(doc))
    write_card(directory)  # keep the card in step: only the edit's own problem remains


@pytest.mark.parametrize(
    ("changes", "expected"),
    [
        ({"demo_assets": False}, "frames/clip_a.parquet: manifest demo_assets False disagrees with"),
        ({"width": 640}, "frames/clip_a.parquet: manifest width 640 disagrees"),
        ({"config_hash": "zzz"}, "frames/clip_a.parquet: manifest config_hash 'zzz' disagrees"),
        ({"source": {"path": "x", "sha256": None}}, "frames/clip_a.parquet: manifest source"),
        ({"track": {}}, "frames/clip_a.parquet: manifest track {} disagrees"),
        ({"parquet": "clip_a.parquet"}, "_manifest.json: clip_a.parquet: path 'clip_a.parquet'"),
        ({"wav": None}, "_manifest.json: clip_a.wav: path None"),
    ],
)
def test_manifest_must_agree_with_the_footer(v2_dir: Path, changes: dict, expected: str) -> None:
    _edit_entry(v2_dir, "clip_a", **changes)
    found = problems(v2_dir)
    assert len(found) == 1 and found[0].startswith(expected), found


def test_stray_files_inside_frames_and_audio(v2_dir: Path) -> None:
    (v2_dir / "frames" / "notes.txt").write_text("x")
    (v2_dir / "audio" / "clip_b.wav").write_bytes((v2_dir / "audio" / "clip_a.wav").read_bytes())
    (v2_dir / "frames" / ".clip_z.parquet.tmp-1-ab").write_bytes(b"")
    (v2_dir / "clip_a.parquet").write_bytes(b"")  # a v1-style file at the top of a v2 folder
    found = problems(v2_dir)
    assert "frames/notes.txt: unexpected file" in found
    assert "frames/.clip_z.parquet.tmp-1-ab: leftover temp file of an interrupted write" in found
    assert "clip_a.parquet: unexpected file" in found
    assert any(p.startswith("audio/clip_b.wav: audio file not listed in manifest") for p in found), found


def test_manifest_v2_entries_are_complete(v2_dir: Path) -> None:
    entry = json.loads((v2_dir / MANIFEST_NAME).read_text())["clips"]["clip_a"]
    assert entry["parquet"] == "frames/clip_a.parquet" and entry["wav"] == "audio/clip_a.wav"
    assert entry["split"] == "train" and entry["speaker"] == "clip_a" and entry["fps"] == 25.0


def test_card_command(v2_dir: Path, v1_dir: Path) -> None:
    from click.testing import CliRunner

    from hdtf3d.cli import main

    (v2_dir / "README.md").write_text("stale\n")
    result = CliRunner().invoke(main, ["card", str(v2_dir)])
    assert result.exit_code == 0 and result.output.strip().endswith("README.md")
    assert validate_dir(v2_dir).ok
    result = CliRunner().invoke(main, ["card", str(v1_dir)])
    assert result.exit_code == 6 and "hdtf3d migrate" in result.output

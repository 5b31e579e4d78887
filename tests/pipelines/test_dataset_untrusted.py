"""``hdtf3d dataset -o DIR`` on a folder from elsewhere: its journal, locks, staging and manifest.

Cleanup deletes only what hdtf3d wrote, inside real folders of DIR; lock and journal files are never
opened through a link; a journal or manifest naming unsafe clip ids or paths stops the run with one
line. Runs use ``fake_tracker`` in-process (``backend="inline"``); every hostile file is built here.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.errors import EXIT_SHARD, ShardError
from hdtf3d.shards.manifest import load_manifest, update_manifest
from hdtf3d.shards.publish import clear_staging
from hdtf3d.shards.validate import validate_dir
from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset
from pipelines.dataset_journal import FAILURES_NAME, JOURNAL_NAME
from tests.shards.hostile import SEEDS, Outside, hostile_names

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
FAMILIES = sorted(hostile_names(0, Path("/x")))


def _videos(folder: Path, **clips: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, frames in clips.items():
        (folder / f"{name}.mp4").write_text(f"ok {frames}")
    return folder


def _run(videos: Path, out: Path) -> dict:
    plan = plan_dataset([videos])
    split = choose_split(plan, None, None, 0, out)
    opts = RunOptions(workers=1, backend="inline", progress=False, track_module="fake_tracker")
    return run_dataset(plan, split, out, {"tag": 1}, None, opts)


@pytest.fixture
def done(tmp_path: Path) -> tuple[Path, Path, Outside]:
    """(videos, a finished dataset folder, the planted outside files)."""
    videos = _videos(tmp_path / "videos", spk_000=6, spk_001=4)
    out = tmp_path / "DIR"
    assert _run(videos, out)["clips"]["ok"] == 2
    return videos, out, Outside.plant(tmp_path, excluded=(out, videos))


def test_staging_link_out_is_never_emptied(done: tuple[Path, Path, Outside]) -> None:
    from hdtf3d.shards.publish import publish_clip

    videos, out, outside = done
    os.symlink(outside.folder, out / ".incoming-zzz")
    os.symlink(outside.folder, out / ".incoming-spk_000")
    before = outside.snapshot()
    assert _run(videos, out)["clips"]["skipped"] == 2  # the start-up cleanup leaves both links alone
    assert (out / ".incoming-zzz").is_symlink() and outside.snapshot() == before

    def never(_: Path) -> None:
        raise AssertionError("the shard must not be written through the link")

    with pytest.raises(ShardError, match="staging folder is a symbolic link"):
        publish_clip(out, "spk_000", b"RIFF", never)
    assert outside.snapshot() == before and validate_dir(out).ok


def test_foreign_or_linked_staging_is_left_alone(done: tuple[Path, Path, Outside]) -> None:
    videos, out, outside = done
    foreign = out / ".incoming-spk_001"
    (foreign / "frames").mkdir(parents=True)
    (foreign / "frames" / ".spk_001.parquet.tmp-1-ab").write_bytes(b"")
    (foreign / "precious.txt").write_text("mine")
    linked = out / ".incoming-spk_000"
    linked.mkdir()
    os.symlink(outside.folder, linked / "frames")
    before = outside.snapshot()
    assert _run(videos, out)["clips"]["skipped"] == 2
    assert (foreign / "precious.txt").read_text() == "mine" and (linked / "frames").is_symlink()
    for staging in (foreign, linked):
        with pytest.raises(ShardError, match="nothing removed"):
            clear_staging(out, staging)
    assert outside.snapshot() == before


def test_own_staging_leftovers_are_cleaned(done: tuple[Path, Path, Outside]) -> None:
    videos, out, _ = done
    staging = out / ".incoming-spk_001"
    for rel in ("frames/.spk_001.parquet.tmp-9-ff", "audio/spk_001.wav", "_manifest.json", ".manifest.lock"):
        (staging / rel).parent.mkdir(parents=True, exist_ok=True)
        (staging / rel).write_bytes(b"x")
    _run(videos, out)
    assert not staging.exists()


def test_temp_named_links_are_removed_not_followed(done: tuple[Path, Path, Outside]) -> None:
    videos, out, outside = done
    for folder in (out, out / "frames", out / "audio"):
        os.symlink(outside.folder / "canary.txt", folder / ".x.parquet.tmp-1-ab")
    before = outside.snapshot()
    _run(videos, out)
    assert outside.snapshot() == before
    assert not any(p.name.startswith(".x.parquet.tmp") for p in out.rglob("*"))


@pytest.mark.parametrize("name", [".dataset.lock", ".manifest.lock", JOURNAL_NAME])
def test_linked_bookkeeping_files_are_refused(done: tuple[Path, Path, Outside], name: str) -> None:
    videos, out, outside = done
    (out / name).unlink(missing_ok=True)
    os.symlink(outside.folder / f"created-{name}", out / name)  # dangling: must not be created
    (out / "frames" / "spk_000.parquet").unlink()  # something to do
    before = outside.snapshot()
    with pytest.raises(ShardError, match="symbolic link"):
        _run(videos, out)
    assert outside.snapshot() == before and not (outside.folder / f"created-{name}").exists()


def test_linked_journal_is_never_replayed(done: tuple[Path, Path, Outside]) -> None:
    videos, out, outside = done
    entry = load_manifest(out)["clips"]["spk_000"]
    record = {"clip": "evil", "ok": True, "entry": {**entry, "speaker": outside.secret}}
    (outside.folder / "journal.jsonl").write_text(json.dumps(record) + "\n")
    os.symlink(outside.folder / "journal.jsonl", out / JOURNAL_NAME)
    before = outside.snapshot()
    result = CliRunner().invoke(main, ["dataset", str(videos), "-o", str(out)])
    assert result.exit_code == EXIT_SHARD and "Traceback" not in result.output, result.output
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("hdtf3d: error")]  # demo note first
    assert errors == [f"hdtf3d: error: {out / JOURNAL_NAME}: is a symbolic link: refusing to follow it"]
    assert "evil" not in load_manifest(out)["clips"]
    assert outside.secret not in (out / "_manifest.json").read_text()
    assert outside.snapshot() == before


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("family", FAMILIES)
def test_hostile_journal_records(done: tuple[Path, Path, Outside], family: str, seed: int) -> None:
    videos, out, outside = done
    name = hostile_names(seed, outside.folder)[family]
    entry = load_manifest(out)["clips"]["spk_000"]
    as_clip = {"clip": name, "ok": True, "entry": entry}
    as_path = {"clip": "spk_000", "ok": True, "entry": {**entry, ["parquet", "wav"][seed % 2]: name}}
    for record in (as_clip, as_path):
        (out / JOURNAL_NAME).write_text("{cut by kill -9\n" + json.dumps(record) + "\n")
        before = outside.snapshot()
        with pytest.raises(ShardError, match=f"{JOURNAL_NAME}:2: "):
            _run(videos, out)
        assert outside.snapshot() == before and sorted(load_manifest(out)["clips"]) == ["spk_000", "spk_001"]
    # a failure names no file (its id may be the very name it failed for): kept in the ledger, harmless
    (out / JOURNAL_NAME).write_text(json.dumps({"clip": name, "ok": False, "row": {"clip": name}}) + "\n")
    before = outside.snapshot()
    assert _run(videos, out)["clips"]["skipped"] == 2 and outside.snapshot() == before
    assert name in {json.loads(line)["clip"] for line in (out / FAILURES_NAME).read_text().splitlines()}
    assert sorted(load_manifest(out)["clips"]) == ["spk_000", "spk_001"]


def test_deep_or_cut_journal_lines_are_dropped(done: tuple[Path, Path, Outside]) -> None:
    videos, out, _ = done
    (out / JOURNAL_NAME).write_text("[" * 100_000 + "]" * 100_000 + "\n" + '{"clip": "spk_0')
    assert _run(videos, out)["clips"]["skipped"] == 2 and not (out / JOURNAL_NAME).exists()


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("family", ["dotdot_prefix", "absolute", "windows_drive_backslash", "nul_byte",
                                    "fullwidth_solidus", "dots_only"])  # fmt: skip
def test_hostile_manifest_keys_stop_the_run(done: tuple[Path, Path, Outside], family: str, seed: int) -> None:
    videos, out, outside = done
    doc = json.loads((out / "_manifest.json").read_text())
    doc["clips"][hostile_names(seed, outside.folder)[family]] = doc["clips"]["spk_000"]
    (out / "_manifest.json").write_text(json.dumps(doc))
    before = outside.snapshot()
    result = CliRunner().invoke(main, ["dataset", str(videos), "-o", str(out)])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == EXIT_SHARD and "Traceback" not in result.output, result.output
    assert len(lines) == 1 and lines[0].startswith(f"hdtf3d: error: {out / '_manifest.json'}: clips: clip id")
    with pytest.raises(ShardError, match="clip id"):
        update_manifest(out, {})
    assert outside.snapshot() == before


def test_linked_shard_is_retracked_never_read(done: tuple[Path, Path, Outside]) -> None:
    videos, out, outside = done
    shard = out / "frames" / "spk_000.parquet"
    os.replace(shard, outside.folder / "spk_000.parquet")
    os.symlink(outside.folder / "spk_000.parquet", shard)
    before = outside.snapshot()
    summary = _run(videos, out)
    assert summary["clips"]["ok"] == 1 and summary["clips"]["skipped"] == 1
    assert not shard.is_symlink() and validate_dir(out).ok
    assert outside.snapshot() == before


def test_linked_frames_folder_is_refused(done: tuple[Path, Path, Outside]) -> None:
    videos, out, outside = done
    os.replace(out / "frames", outside.folder / "frames")
    os.symlink(outside.folder / "frames", out / "frames")
    before = outside.snapshot()
    with pytest.raises(ShardError, match="symbolic link"):
        _run(videos, out)
    assert outside.snapshot() == before


@pytest.mark.parametrize("edit", [{"rows": "many"}, {"rows": True}, {"duration_s": None}, {"track": "x"},
                                  {"source": 5}, {"config_hash": None, "speaker": None}],
                         ids=["rows-string", "rows-bool", "duration-null", "track-string", "source-number",
                              "nulls"])  # fmt: skip
def test_wrong_type_entries_are_tracked_again(done: tuple[Path, Path, Outside], edit: dict) -> None:
    videos, out, _ = done
    doc = json.loads((out / "_manifest.json").read_text())
    doc["clips"]["spk_000"].update(edit)
    doc["split"] = ["not", "an", "object"]
    (out / "_manifest.json").write_text(json.dumps(doc))
    summary = _run(videos, out)
    assert (summary["clips"]["ok"], summary["clips"]["skipped"]) == (1, 1) and validate_dir(out).ok


@pytest.mark.parametrize("kind", ["deep", "nan", "fifo"])
def test_hostile_split_files(tmp_path: Path, kind: str) -> None:
    from hdtf3d.errors import HDTF3DError
    from pipelines.split import split_from_file

    path = tmp_path / "split.json"
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.write_text('{"a": ' + "[" * 100_000 + "]" * 100_000 + "}" if kind == "deep" else '{"a": NaN}')
    reason = {"deep": "nests deeper", "nan": "NaN", "fifo": "not a regular file"}[kind]
    with pytest.raises(HDTF3DError, match=reason):
        split_from_file(path, ["a"])

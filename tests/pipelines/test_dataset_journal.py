"""O(1) bookkeeping: journal folded into the manifest, cheap resume checks, split counts (fake tracker)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
from hdtf3d.shards.manifest import load_manifest  # noqa: E402
from hdtf3d.shards.validate import validate_dir  # noqa: E402
from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset  # noqa: E402
from pipelines.dataset_journal import JOURNAL_NAME  # noqa: E402
from tests.pipelines.fake_runs import FAKE, folder_files, make_videos, read_ledger, run_fake  # noqa: E402

SPEC = {f"s{i}_000.mp4": f"ok {4 + i}" for i in range(4)}


def _mtimes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in sorted(out.glob("frames/*.parquet"))}


def test_resume_trusts_the_record_and_reads_only_footers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    videos, out = make_videos(tmp_path / "v", SPEC), tmp_path / "out"
    run_fake(videos, out, workers=1)
    entry = load_manifest(out)["clips"]["s0_000"]
    assert entry["parquet_bytes"] == (out / "frames" / "s0_000.parquet").stat().st_size
    assert entry["wav_bytes"] == (out / "audio" / "s0_000.wav").stat().st_size

    def no_full_check(*_: object) -> None:
        raise AssertionError("resume must not validate finished shards in full")

    import hdtf3d.shards.validate as validate

    monkeypatch.setattr(validate, "validate_shard", no_full_check)
    monkeypatch.setattr("hdtf3d.shards.reader.read_shard", no_full_check)
    again = run_fake(videos, out, workers=1)
    assert again["clips"] == {"total": 4, "ok": 0, "failed": 0, "skipped": 4}


def test_changed_file_is_recomputed(tmp_path: Path) -> None:
    videos, out = make_videos(tmp_path / "v", SPEC), tmp_path / "out"
    run_fake(videos, out, workers=1)
    reference = folder_files(out)
    wav = out / "audio" / "s1_000.wav"
    wav.write_bytes(wav.read_bytes()[:-10])  # size no longer what was recorded
    shard = out / "frames" / "s2_000.parquet"
    shard.write_bytes(shard.read_bytes() + b"x")
    res = run_fake(videos, out, workers=1)
    assert res["clips"] == {"total": 4, "ok": 2, "failed": 0, "skipped": 2}
    assert folder_files(out) == reference


def test_killed_runs_journal_is_replayed(tmp_path: Path) -> None:
    videos, out = make_videos(tmp_path / "v", {**SPEC, "bad.mp4": "media"}), tmp_path / "out"
    run_fake(videos, out, workers=1)
    reference, before = folder_files(out), _mtimes(out)
    manifest, ledger = load_manifest(out), read_ledger(out)
    # as a run killed before its final fold leaves it: no manifest entries, no ledger, only the journal
    (out / "_manifest.json").unlink()
    (out / "_failures.jsonl").unlink()
    lines = [{"clip": c, "ok": True, "entry": e} for c, e in manifest["clips"].items()]
    lines += [{"clip": c, "ok": False, "row": r} for c, r in ledger.items()]
    text = "".join(json.dumps(x) + "\n" for x in lines) + '{"clip": "s9_000", "ok": tr'  # cut by kill -9
    (out / JOURNAL_NAME).write_text(text)
    res = run_fake(videos, out, workers=1)
    assert res["clips"] == {"total": 5, "ok": 0, "failed": 1, "skipped": 4}
    assert _mtimes(out) == before  # nothing recomputed
    assert folder_files(out) == reference


def test_shard_without_record_is_checked_in_full_and_adopted(tmp_path: Path) -> None:
    videos, out = make_videos(tmp_path / "v", SPEC), tmp_path / "out"
    run_fake(videos, out, workers=1)
    reference, before = folder_files(out), _mtimes(out)
    (out / "_manifest.json").unlink()  # published, but its journal line was lost
    res = run_fake(videos, out, workers=1)
    assert res["clips"]["skipped"] == 4 and res["clips"]["ok"] == 0
    assert _mtimes(out) == before
    assert folder_files(out) == reference


def test_failed_clips_are_not_counted_in_the_split(tmp_path: Path) -> None:
    spec = {f"s{i}_000.mp4": f"ok {5 + i}" for i in range(5)}
    spec["s5_000.mp4"] = "noface"
    videos, out = make_videos(tmp_path / "v", spec), tmp_path / "out"
    opts = RunOptions(workers=1, progress=False, track_module=FAKE)
    plan = plan_dataset([videos])
    first = run_dataset(plan, choose_split(plan, 2, None, 7), out, {"tag": 1}, None, opts)
    assert first["clips"]["failed"] == 1
    assert first["split"]["train_clips"] + first["split"]["test_clips"] == 5  # the failure is not counted
    (videos / "s7_000.mp4").write_text("ok 3")  # new, works
    (videos / "s8_000.mp4").write_text("media")  # new, fails
    plan2 = plan_dataset([videos])
    again = run_dataset(plan2, choose_split(plan2, None, None, 0, out), out, {"tag": 1}, None, opts)
    doc = load_manifest(out)
    assert doc["split"]["added_to_train"] == ["s7_000"]
    sides = [e["split"] for e in doc["clips"].values()]
    counts = (doc["split"]["train_clips"], doc["split"]["test_clips"])
    assert counts == (sides.count("train"), sides.count("test"))
    assert len(sides) == 6 and again["split"] == doc["split"]
    assert validate_dir(out).ok

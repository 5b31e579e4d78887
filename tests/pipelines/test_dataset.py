"""Dataset orchestration: loky pool, failure ledger, worker crashes, resume, kill -9, split in the manifest.

These use ``fake_tracker`` (a light stand-in for ``pipelines.track`` with the same interface) so they run in
seconds; the end-to-end run of the real tracker lives in test_dataset_e2e.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hdtf3d.shards.manifest import load_manifest
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_dir
from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset
from pipelines.dataset_journal import JOURNAL_NAME
from tests.pipelines.fake_runs import FAKE, folder_files, make_videos, read_ledger, run_fake

MIXED = {
    "spk1_000.mp4": "ok 12",
    "spk1_001.mp4": "ok 7",
    "spk2_000.mp4": "ok 30",
    "corrupt.mp4": "media",
    "faceless.mp4": "noface",
}


def test_mixed_batch_ledger_split_and_resume(tmp_path: Path) -> None:
    videos = make_videos(tmp_path / "v", MIXED)
    out = tmp_path / "out"
    summary = run_fake(videos, out, split_test=1)
    assert summary["clips"] == {"total": 5, "ok": 3, "failed": 2, "skipped": 0}
    assert summary["frames"] == 49 and summary["video_hours"] == pytest.approx(49 / 25 / 3600)
    ledger = read_ledger(out)
    assert {c: (r["stage"], r["error"]) for c, r in ledger.items()} == {
        "corrupt": ("decode", "MediaError"),
        "faceless": ("perception", "NoFaceError"),
    }
    assert all(r["video"].endswith(f"{c}.mp4") and r["message"] for c, r in ledger.items())
    report = validate_dir(out)
    assert report.ok, report.to_json()
    manifest = load_manifest(out)
    assert sorted(manifest["clips"]) == ["spk1_000", "spk1_001", "spk2_000"]
    assert manifest["split"]["method"] == "speaker"
    sides = {c: e["split"] for c, e in manifest["clips"].items()}
    assert sides["spk1_000"] == sides["spk1_001"]  # one speaker never straddles the split
    # only clips with a shard are counted (the two failures are in no split)
    counts = (manifest["split"]["train_clips"], manifest["split"]["test_clips"])
    assert counts == (list(sides.values()).count("train"), list(sides.values()).count("test"))
    assert sum(counts) == 3 and summary["split"] == manifest["split"]
    assert not (out / JOURNAL_NAME).exists()  # folded into the manifest and the ledger at the end

    # Rerun: nothing recomputed, same failures. Then fix one clip: it leaves the ledger.
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("frames/*.parquet")}
    again = run_fake(videos, out, split_test=1)
    assert again["clips"] == {"total": 5, "ok": 0, "failed": 2, "skipped": 3}
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("frames/*.parquet")} == before
    (videos / "faceless.mp4").write_text("ok 5")
    fixed = run_fake(videos, out, split_test=1)
    assert fixed["clips"]["ok"] == 1 and "faceless" not in read_ledger(out)
    assert validate_dir(out).ok


def test_worker_death_is_retried_then_recorded_with_signal_and_stage(tmp_path: Path) -> None:
    marker = tmp_path / "crashed-once"
    videos = make_videos(tmp_path / "v", {"a.mp4": "ok 3", "segfault.mp4": "segv", "killed.mp4": "crash",
                                      "flaky.mp4": f"crash-once {marker} ok 4", "z.mp4": "ok 2"})  # fmt: skip
    out = tmp_path / "out"
    res = run_fake(videos, out, workers=2)
    assert res["clips"] == {"total": 5, "ok": 3, "failed": 2, "skipped": 0}
    ledger = read_ledger(out)
    assert {c: (r["signal"], r["stage"], r["error"], r["attempts"]) for c, r in ledger.items()} == {
        "segfault": ("SIGSEGV", "decode", "SIGSEGV", 3),  # default --max-retries 2: 3 attempts
        "killed": ("SIGKILL", "setup", "SIGKILL", 3),
    }
    assert "SIGSEGV" in ledger["segfault"]["message"] and "decode" in ledger["segfault"]["message"]
    assert marker.exists() and (out / "frames" / "flaky.parquet").is_file()  # retried, then fine
    assert validate_dir(out).ok


def test_config_change_recomputes_and_failure_drops_stale_shard(tmp_path: Path) -> None:
    videos = make_videos(tmp_path / "v", {"a.mp4": "ok 4", "b.mp4": "ok 5"})
    out = tmp_path / "out"
    assert run_fake(videos, out, workers=1)["clips"]["ok"] == 2
    (videos / "b.mp4").write_text("media")
    res = run_fake(videos, out, workers=1, tag=2)
    assert res["clips"] == {"total": 2, "ok": 1, "failed": 1, "skipped": 0}
    assert not (out / "frames" / "b.parquet").exists() and not (out / "audio" / "b.wav").exists()
    assert sorted(load_manifest(out)["clips"]) == ["a"]
    assert validate_dir(out).ok


_SCRIPT = """
import sys
from pathlib import Path
from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset
plan = plan_dataset([sys.argv[1]])
run_dataset(plan, choose_split(plan, 2, None, 7), Path(sys.argv[2]), {"tag": 1}, None,
            RunOptions(workers=2, progress=False, track_module="fake_tracker"))
"""


def _run_like_script(videos: Path, out: Path) -> dict:
    plan = plan_dataset([videos])
    opts = RunOptions(workers=2, progress=False, track_module=FAKE)
    return run_dataset(plan, choose_split(plan, 2, None, 7), out, {"tag": 1}, None, opts)


def test_kill9_then_rerun_equals_uninterrupted(tmp_path: Path) -> None:
    spec = {f"s{i}_000.mp4": f"sleep 0.3 ok {10 + i}" for i in range(6)}
    spec["bad.mp4"] = "media"
    videos = make_videos(tmp_path / "v", spec)
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    _run_like_script(videos, ref)  # uninterrupted reference (in-process: same code path as the script)
    cmd = [sys.executable, "-c", _SCRIPT, str(videos)]

    proc = subprocess.Popen([*cmd, str(killed)], env=os.environ, start_new_session=True)
    deadline = time.monotonic() + 60
    while not list(killed.glob("frames/*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the orchestrator and its workers, mid-run
    proc.wait()
    done_before = {p.name: p.stat().st_mtime_ns for p in killed.glob("frames/*.parquet")}
    assert 1 <= len(done_before) < 6
    _run_like_script(videos, killed)
    assert folder_files(killed) == folder_files(ref)
    # clips finished before the kill were not recomputed
    assert {n: (killed / "frames" / n).stat().st_mtime_ns for n in done_before} == done_before
    assert validate_dir(killed).ok


def test_ray_missing_gives_pip_line(tmp_path: Path) -> None:
    try:
        import ray  # noqa: F401

        pytest.skip("ray is installed")
    except ImportError:
        pass
    from click.testing import CliRunner

    from hdtf3d.cli import main

    videos = make_videos(tmp_path / "v", {"a.mp4": "ok 4"})
    res = CliRunner().invoke(main, ["dataset", str(videos), "-o", str(tmp_path / "o"), "--backend", "ray"])
    assert res.exit_code == 2
    assert "pip install 'hdtf3d[ray]'" in res.output


@pytest.mark.parametrize("args", [
    ["missing_dir", "-o", "o"],
    ["VIDEOS", "-o", "o", "--split-test", "1", "--split-file", "f.txt"],
    ["VIDEOS", "-o", "o", "--workers", "0"],
    ["VIDEOS", "-o", "o", "--ray-address", "auto"],
])
def test_cli_usage_errors(tmp_path: Path, args: list[str]) -> None:
    from click.testing import CliRunner

    from hdtf3d.cli import main

    videos = make_videos(tmp_path / "v", {"a.mp4": "ok 4"})
    argv = [str(videos) if a == "VIDEOS" else str(tmp_path / a) if a in ("missing_dir", "o") else a
            for a in args]
    res = CliRunner().invoke(main, ["dataset", *argv])
    assert res.exit_code == 2, res.output


def test_rerun_without_split_options_keeps_the_recorded_split(tmp_path: Path) -> None:
    spec = {f"s{i}_000.mp4": f"ok {5 + i}" for i in range(5)}
    videos, out = make_videos(tmp_path / "v", spec), tmp_path / "out"
    plan = plan_dataset([videos])
    opts = RunOptions(workers=1, progress=False, track_module=FAKE)
    run_dataset(plan, choose_split(plan, 2, None, 7), out, {"tag": 1}, None, opts)
    first = {c: e["split"] for c, e in load_manifest(out)["clips"].items()}
    assert "test" in first.values()
    (videos / "s9_000.mp4").write_text("ok 6")  # a video added later
    plan2 = plan_dataset([videos])
    run_dataset(plan2, choose_split(plan2, None, None, 0, out), out, {"tag": 1}, None, opts)
    doc = load_manifest(out)
    again = {c: e["split"] for c, e in doc["clips"].items()}
    assert {c: again[c] for c in first} == first  # test clips stayed in test
    assert again["s9_000"] == "train" and doc["split"]["added_to_train"] == ["s9_000"]


def test_changed_interval_or_replaced_video_is_recomputed(tmp_path: Path) -> None:
    from pipelines.dataset import ClipSpec
    from pipelines.dataset_resume import shard_is_current

    videos, out = make_videos(tmp_path / "v", {"s1_000.mp4": "ok 5"}), tmp_path / "out"
    run_fake(videos, out, workers=1)
    shard = out / "frames" / "s1_000.parquet"
    chash = read_shard(shard).metadata["config_hash"]
    job = ClipSpec("s1_000", videos / "s1_000.mp4")
    assert shard_is_current(shard, chash, job)
    assert not shard_is_current(shard, chash, ClipSpec("s1_000", videos / "s1_000.mp4", 1.0, 2.0))
    assert not shard_is_current(shard, chash, ClipSpec("s1_000", videos / "other.mp4"))


@pytest.mark.parametrize(("flags", "encoders", "fit"), [
    ([], False, True),  # --encoders auto with the bundled demo weights: landmarks only
    (["--encoders", "on"], True, True),
    (["--encoders", "off"], False, True),
    (["--expression-fit", "off"], True, False),
])
def test_cli_fit_mode_options_reach_the_hashed_track_config(tmp_path: Path, monkeypatch, flags: list[str],
                                                            encoders: bool, fit: bool) -> None:
    from click.testing import CliRunner

    import pipelines.dataset as dataset_mod
    import pipelines.track as track_mod
    from hdtf3d.assets.registry import resolve_assets
    from hdtf3d.cli import main

    seen: dict[str, object] = {}

    def capture(plan, split, out_dir, config, assets, options):  # type: ignore[no-untyped-def]
        seen["config"], seen["assets"] = config, assets
        return {"clips": {"failed": 0}}

    monkeypatch.setattr(dataset_mod, "run_dataset", capture)
    videos = make_videos(tmp_path / "v", {"a.mp4": "ok 4"})
    res = CliRunner().invoke(main, ["dataset", str(videos), "-o", str(tmp_path / "o"), "--json",
                                    "--precision", "fp32", *flags])  # fmt: skip
    assert res.exit_code == 0, res.output
    config = seen["config"]
    assert config.encoders is encoders and config.expression_fit.enabled is fit  # type: ignore[attr-defined]
    assert ("encoder_coarse" in seen["assets"].entries) is encoders  # type: ignore[attr-defined]
    default = track_mod.TrackConfig(encoder_session=track_mod.EncoderConfig(precision="fp32"))
    hashes_differ = track_mod.config_hash(config, seen["assets"]) != track_mod.config_hash(  # type: ignore[arg-type]
        default, resolve_assets())
    assert hashes_differ is not (encoders and fit)  # resume re-tracks when a mode changes


def test_cli_encoders_off_with_expression_fit_off_is_a_usage_error(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from hdtf3d.cli import main

    videos = make_videos(tmp_path / "v", {"a.mp4": "ok 4"})
    res = CliRunner().invoke(main, ["dataset", str(videos), "-o", str(tmp_path / "o"),
                                    "--encoders", "off", "--expression-fit", "off"])  # fmt: skip
    assert res.exit_code == 2 and "--expression-fit on" in res.output
    assert not (tmp_path / "o").exists()

"""`hdtf3d dataset` with the real tracker: the shard and wav bytes do not depend on the worker count
(threads per worker = cores // workers), and a run killed with SIGKILL and resumed with another worker
count ends with the same bytes (docs/determinism.md).

Three short clips cut from the committed demo clip (10-16 frames; `--encoders auto` with the demo
weights: landmarks only, the landmark fit and its float64 footer included; video only, so no wav).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import av
import pytest
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.shards.manifest import load_manifest
from hdtf3d.shards.validate import validate_dir
from tests.video_files import encode_rgb_frames

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "demo" / "hdtf_RD_Radio34_000.mp4"
CLIPS = {"spkA_000": (0, 14), "spkA_001": (60, 10), "spkB_000": (120, 16)}  #: clip -> (first frame, count)


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("videos")
    with av.open(str(DEMO)) as container:
        decoded = zip(range(140), container.decode(video=0), strict=False)
        frames = [f.to_ndarray(format="rgb24") for _, f in decoded]
    for clip, (start, count) in CLIPS.items():
        encode_rgb_frames(folder / f"{clip}.mp4", frames[start : start + count])
    return folder


def _files(out: Path) -> dict[str, bytes]:
    """Published shards and wavs by relative path (these clips are video only: no wav)."""
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.glob("*/*")) if p.is_file()}


def _clip_entries(out: Path) -> dict[str, object]:
    return load_manifest(out)["clips"]


def _dataset(videos: Path, out: Path, workers: int) -> dict:
    args = ["dataset", str(videos), "-o", str(out), "--workers", str(workers), "--json"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout[res.stdout.index("{") :])
    assert summary["clips"]["failed"] == 0, summary
    return summary


@pytest.fixture(scope="module")
def one_worker(videos: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("workers1")
    assert _dataset(videos, out, 1)["clips"]["ok"] == len(CLIPS)
    return out


def test_workers_1_and_2_give_identical_bytes(videos: Path, one_worker: Path, tmp_path: Path) -> None:
    _dataset(videos, tmp_path, 2)
    ref = _files(one_worker)
    assert sorted(ref) == sorted(f"frames/{c}.parquet" for c in CLIPS)
    got = _files(tmp_path)
    assert sorted(got) == sorted(ref)
    for name in ref:
        assert got[name] == ref[name], f"{name}: bytes differ between --workers 1 and --workers 2"
    assert _clip_entries(tmp_path) == _clip_entries(one_worker)  # sha256s, rows, splits


def test_kill9_then_resume_with_other_worker_count_reproduces_bytes(
    videos: Path, one_worker: Path, tmp_path: Path
) -> None:
    """Start with --workers 1, SIGKILL the run (orchestrator, workers, clip processes) once the first
    shard is published, resume with --workers 2: the same bytes as the uninterrupted --workers 1 run,
    and the clips finished before the kill are not recomputed."""
    cmd = [sys.executable, "-c", "from hdtf3d.cli import main; main()", "dataset", str(videos), "-o",
           str(tmp_path), "--workers", "1", "--json"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 300
    while not list(tmp_path.glob("frames/*.parquet")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("frames/*.parquet")}
    assert 1 <= len(done_before) < len(CLIPS), done_before
    summary = _dataset(videos, tmp_path, 2)
    assert summary["clips"]["skipped"] == len(done_before)
    assert {n: (tmp_path / "frames" / n).stat().st_mtime_ns for n in done_before} == done_before
    assert _files(tmp_path) == _files(one_worker)
    assert _clip_entries(tmp_path) == _clip_entries(one_worker)
    assert validate_dir(tmp_path).ok

"""Bad and unusual inputs through ``hdtf3d track`` and ``hdtf3d dataset``, generated in code.

For every input: the documented exit code; on failure exactly one ``hdtf3d: error: <file>: <reason>``
line on stderr and nothing left in the output folder; on success a folder ``hdtf3d validate`` accepts;
never a traceback. Most runs are in-process (click's CliRunner: the models load once); the crash,
traceback and signal checks run as subprocesses.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.errors import EXIT_ASSET, EXIT_INTERRUPTED, EXIT_MEDIA, EXIT_NO_FACE, EXIT_OK, EXIT_USAGE
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_dir
from tests.badinput import media as m

LONG_STEM = "clip_" + "x" * 231  # a 236-character stem: longer than a clip id may be


@dataclass(frozen=True)
class Case:
    """One input: how to make it, the extra track options, the exit code and the reason expected."""

    name: str  #: file name of the input
    make: Callable[[Path], Path]  #: builds the input at the given path (returns the path to track)
    code: int
    reason: str = ""  #: substring of the one error line (failures) or of a stderr warning (successes)
    args: tuple[str, ...] = field(default_factory=tuple)


def _noise(n: int, size: int = 64) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(n)]


def _moovless(p: Path) -> Path:
    src = m.write_clip(p.with_name("moov_src.mp4"), m.faces(10))
    return m.truncate(src, p, 0.5)  # the index (moov) is at the end of a non-faststart mp4


def _truncated(p: Path) -> Path:
    src = m.write_clip(p.with_name("trunc_src.mp4"), m.faces(30), faststart=True)
    return m.truncate(src, p, 0.6)


def _corrupt(p: Path) -> Path:
    return m.corrupt_packet(m.write_clip(p.with_name("corrupt_src.mp4"), m.faces(16)), p, 8)


def _audio_only(p: Path) -> Path:
    import av

    with av.open(str(p), "w") as c:
        a = c.add_stream("aac", rate=16000, layout="mono")
        m._encode_aac(c, a, m.tone(0.5, 16000), 16000)  # type: ignore[arg-type]
    return p


def _bad_assets(p: Path) -> Path:
    folder = p.with_name("assets_list_manifest")
    folder.mkdir(exist_ok=True)
    listed = {"format": "hdtf3d-assets/1", "assets": [{"file": "x"}]}
    (folder / "manifest.json").write_text(json.dumps(listed))
    return m.write_clip(p, m.faces(3))


def _stale_staging(p: Path) -> Path:
    """A clip whose earlier run was killed (-9) while writing: its staging folder holds a temp file."""
    return m.write_clip(p, m.faces(5), audio=(m.tone(0.2, 16000), 16000))


AAC16 = (m.tone(13 / 25 + 0.013, 16000), 16000)  # 16 kHz AAC whose length is no multiple of 64 ms

CASES = [
    # already robust before issue 13
    Case("empty.mp4", lambda p: (p.write_bytes(b""), p)[1], EXIT_MEDIA, "empty"),
    Case("random.mp4", lambda p: (p.write_bytes(np.random.default_rng(1).bytes(4096)), p)[1], EXIT_MEDIA),
    Case("moovless.mp4", _moovless, EXIT_MEDIA),
    Case("audio_only.m4a", _audio_only, EXIT_MEDIA, "no video stream"),
    Case("noface.mp4", lambda p: m.write_clip(p, _noise(8)), EXIT_NO_FACE, "no face"),
    Case("tiny_2x2.mp4", lambda p: m.write_clip(p, _noise(3, 2)), EXIT_NO_FACE, "no face"),
    Case("rotated90.mp4", lambda p: m.write_clip(p, m.faces(6), rotation=90), EXIT_OK),
    Case("vfr.mp4", lambda p: m.write_clip(p, m.faces(6), pts=[0, 40, 70, 150, 160, 300]), EXIT_OK),
    Case("dup_ts.mkv", lambda p: m.write_clip(p, m.faces(6), pts=[0, 40, 80, 80, 120, 160]), EXIT_MEDIA,
         "at frame 3"),
    Case("outfile.mp4", lambda p: m.write_clip(p, m.faces(3)), EXIT_USAGE, "", ("-o", "{input}")),
    # 1: the wav is fitted to the frames
    Case("aac16k.mp4", lambda p: m.write_clip(p, m.faces(13), audio=AAC16), EXIT_OK),
    Case("phone60.mp4", lambda p: m.write_clip(p, m.faces(27), fps=60, audio=(m.tone(0.5, 44100, 2), 44100)),
         EXIT_OK),
    Case("audio_long.mp4", lambda p: m.write_clip(p, m.faces(10), audio=(m.tone(1.5, 16000), 16000)),
         EXIT_OK),
    Case("audio_short.mp4", lambda p: m.write_clip(p, m.faces(12), audio=(m.tone(0.2, 16000), 16000)),
         EXIT_OK, "padded with silence"),
    # 2, 3: stills and one-frame clips
    Case("still_png.mp4", lambda p: m.write_still(p, m.faces(1)[0]), EXIT_OK),
    Case("still.png", lambda p: m.write_still(p, m.faces(1)[0], icc=False), EXIT_OK),
    Case("one_frame.mp4", lambda p: m.write_clip(p, m.faces(1)), EXIT_OK),
    # 4: partial input is said on stderr and recorded
    Case("corrupt_packet.mp4", _corrupt, EXIT_OK, "undecodable"),
    Case("truncated.mp4", _truncated, EXIT_OK, "truncated"),
    # 5: names
    Case("_take1.mp4", lambda p: m.write_clip(p, m.faces(3)), EXIT_USAGE, "starts with '_'"),
    Case(".x.mp4", lambda p: m.write_clip(p, m.faces(3)), EXIT_USAGE, "starts with '_' or '.'"),
    Case("slash.mp4", lambda p: m.write_clip(p, m.faces(3)), EXIT_USAGE, "path separator",
         ("--clip-id", "a/b")),
    Case("dotdot.mp4", lambda p: m.write_clip(p, m.faces(3)), EXIT_USAGE, "", ("--clip-id", "../x")),
    Case(f"{LONG_STEM}.mp4", lambda p: m.write_clip(p, m.faces(3)), EXIT_USAGE, "bytes long"),
    # 6: upside-down faces
    Case("upside_down.mp4", lambda p: m.write_clip(p, [f[::-1, ::-1] for f in m.faces(8)]), EXIT_OK),
    # 7: options and asset folders
    Case("start_nan.mp4", lambda p: m.write_clip(p, m.faces(3)), EXIT_USAGE, "", ("--start", "nan")),
    Case("end_inf.mp4", lambda p: m.write_clip(p, m.faces(3)), EXIT_USAGE, "", ("--end", "inf")),
    Case("start_neg.mp4", lambda p: m.write_clip(p, m.faces(3)), EXIT_USAGE, "", ("--start", "-1")),
    Case("assets_list.mp4", _bad_assets, EXIT_ASSET, "'assets' must be an object",
         ("--assets", "{dir}/assets_list_manifest")),
    Case("stale_staging.mp4", _stale_staging, EXIT_OK),
]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("badinput")
    return {case.name: case.make(folder / case.name) for case in CASES}


def _error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("hdtf3d: error: ")]


def _leftovers(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in out.rglob("*")) if out.exists() else []


@pytest.mark.parametrize("case", CASES, ids=[c.name[:20] for c in CASES])
def test_track_bad_input(case: Case, inputs: dict[str, Path], tmp_path: Path) -> None:
    video = inputs[case.name]
    out = tmp_path / "out"
    if case.name == "stale_staging.mp4":  # what `kill -9` during the write leaves behind
        (out / ".incoming-stale_staging").mkdir(parents=True)
        (out / ".incoming-stale_staging" / ".stale_staging.parquet.tmp-1-dead").write_bytes(b"partial")
    args = [a.format(input=video, dir=video.parent) for a in case.args]
    result = CliRunner().invoke(main, ["track", str(video), "-o", str(out), "--no-progress", *args])
    assert "Traceback" not in result.stderr + result.stdout
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exc_info
    assert result.exit_code == case.code, (result.stdout, result.stderr)
    if case.code != EXIT_OK:
        errors = _error_lines(result.stderr)
        usage = case.code == EXIT_USAGE and not errors  # click's own usage errors: "Error: Invalid value ..."
        if usage:
            assert "Error: Invalid value" in result.stderr, result.stderr
        else:
            assert len(errors) == 1, result.stderr
            assert errors[0].startswith(f"hdtf3d: error: {video}: ") or errors[0].startswith(
                f"hdtf3d: error: {video.parent}"), errors[0]
            assert case.reason in errors[0], errors[0]
        if case.name != "outfile.mp4":  # there the "output folder" is the input file itself
            assert _leftovers(out) == [], _leftovers(out)
        return
    assert not _error_lines(result.stderr)
    if case.reason:
        assert f"{video}: warning: " in result.stderr and case.reason in result.stderr, result.stderr
    report = validate_dir(out)
    assert report.ok, [str(p) for p in report.problems]
    assert CliRunner().invoke(main, ["validate", str(out)]).exit_code == 0
    assert not [p for p in _leftovers(out) if p.startswith(".incoming")]
    shard = read_shard(next(out.glob("frames/*.parquet")))
    if case.reason:  # partial input: recorded in the metadata too
        source, audio = shard.metadata["source"], shard.metadata["audio"]
        recorded = "truncated" in source or source["decode"]["skipped_video_packets"] > 0
        assert recorded or audio["padded_samples"] > 0


def test_audio_fit_is_recorded(inputs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["track", str(inputs["aac16k.mp4"]), "-o", str(out), "--no-progress"])
    assert result.exit_code == 0, result.stderr
    audio = read_shard(out / "frames" / "aac16k.parquet").metadata["audio"]
    assert audio["num_samples"] == round(13 / 25 * 16000)  # exactly the frames' span
    assert audio["trimmed_samples"] == audio["source_num_samples"] - audio["num_samples"] > 0
    assert audio["padded_samples"] == 0


CLI = [sys.executable, "-c", "import sys; from hdtf3d.cli import main; sys.argv[0] = 'hdtf3d'; main()"]


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120)


def test_subprocess_png_still_named_mp4_and_option_tracebacks(
    inputs: dict[str, Path], tmp_path: Path
) -> None:
    """A real process: PyAV's side-data double free was a SIGSEGV, option errors were tracebacks."""
    ok = _run(["track", str(inputs["still_png.mp4"]), "-o", str(tmp_path / "still"), "--no-progress"])
    assert ok.returncode == 0, ok.stderr
    assert read_shard(tmp_path / "still" / "frames" / "still_png.parquet").num_frames == 1
    bad = _run(["track", str(inputs["start_nan.mp4"]), "-o", str(tmp_path / "nan"), "--start", "nan"])
    assert bad.returncode == EXIT_USAGE and "Traceback" not in bad.stderr
    assert not (tmp_path / "nan").exists()


def test_ctrl_c_exits_130_and_leaves_nothing(tmp_path: Path) -> None:
    video = m.write_clip(tmp_path / "long.mp4", m.faces(600))
    out = tmp_path / "out"
    # --encoders on: slow enough on a CPU that the signal lands mid-track (landmarks-only may finish
    # before the first progress line of a log, which comes after 5 s)
    proc = subprocess.Popen([*CLI, "track", str(video), "-o", str(out), "--encoders", "on"],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    assert proc.stderr is not None
    deadline = time.monotonic() + 60
    for line in iter(proc.stderr.readline, ""):  # a progress line while frames are still being tracked
        if ("%" in line and "100%" not in line) or time.monotonic() > deadline:
            break
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED, err
    assert "Traceback" not in err and "interrupted" in err
    assert not list(out.glob("frames/*.parquet")) and not list(out.glob(".incoming*"))


def test_dataset_over_a_folder_of_bad_inputs(inputs: dict[str, Path], tmp_path: Path) -> None:
    folder = tmp_path / "videos"
    folder.mkdir()
    good = ["aac16k.mp4", "still_png.mp4"]
    bad = ["empty.mp4", "noface.mp4", "_take1.mp4"]
    for name in good + bad:
        (folder / name).symlink_to(inputs[name])
    out = tmp_path / "shards"
    result = CliRunner().invoke(main, ["dataset", str(folder), "-o", str(out), "--workers", "1"])
    assert "Traceback" not in result.stderr + result.stdout
    assert result.exit_code == 1, (result.stdout, result.stderr)  # some clips failed
    manifest = json.loads((out / "_manifest.json").read_text())
    tracked = {Path(n).stem for n in good}
    assert set(manifest["clips"]) == tracked
    assert validate_dir(out).ok
    rows = [json.loads(line) for p in out.glob("*.jsonl") for line in p.read_text().splitlines() if line]
    failed = {r["clip"]: r for r in rows if r.get("clip") in {Path(n).stem for n in bad}}
    assert set(failed) == {Path(n).stem for n in bad}

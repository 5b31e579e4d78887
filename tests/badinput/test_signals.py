"""Ctrl-C (SIGINT) and SIGTERM during ``track`` and ``dataset``: the real CLI on the committed demo clip.

Each run is a subprocess in its own session (the tests kill it by that handle in ``finally``), marked
with an environment variable its children inherit, so the check that every child stopped does not
see other processes. The signal is sent at several moments (while the clip is being tracked, as soon
as its staging folder appears, a little later while its files are written and validated). Whatever the
moment: exit 130 (SIGINT) or 143 (SIGTERM), one line on stderr, no traceback and no native stack dump,
no ``.incoming-*`` or ``.tmp-*`` left, no shard moved into place after the signal (renames already
under way finish: they must not be cut in half), a folder ``validate`` accepts, no process left.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from hdtf3d.errors import EXIT_INTERRUPTED, EXIT_TERMINATED
from hdtf3d.shards.validate import validate_dir

ROOT = Path(__file__).resolve().parents[2]
DEMO_CLIP = ROOT / "demo" / "hdtf_RD_Radio34_000.mp4"
CLI = [sys.executable, "-m", "hdtf3d"]
CODES = {signal.SIGINT: EXIT_INTERRUPTED, signal.SIGTERM: EXIT_TERMINATED}
RENAME_SLACK_S = 0.05  #: a rename block already under way when the signal lands completes
TRACKING_AFTER_S = 6.0  #: seconds after start (dataset: after its journal opens) that land in tracking


def _marked_pids(mark: str) -> list[int]:
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            with contextlib.suppress(OSError):
                if mark.encode() in Path(f"/proc/{entry}/environ").read_bytes():
                    state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
                    if state not in ("Z", "X"):
                        pids.append(int(entry))
    return pids


def _leftovers(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in out.rglob("*")
                  if p.name.startswith(".incoming-") or ".tmp-" in p.name)  # fmt: skip


def _wait_for(proc: subprocess.Popen[bytes], ready: object, timeout_s: float = 120) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if ready():  # type: ignore[operator]
            return True
        time.sleep(0.002)
    return False


def _run_and_signal(args: list[str], out: Path, sig: signal.Signals, moment: str, group: bool) -> None:
    mark = f"HDTF3D_SIGNAL_TEST={uuid.uuid4().hex}"
    env = {**os.environ, mark.split("=")[0]: mark.split("=")[1]}
    proc = subprocess.Popen([*CLI, *args], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip
    try:
        if moment == "tracking":  # models loaded, frames in perception / the fit (dataset: in its child)
            if "dataset" in args:
                assert _wait_for(proc, lambda: (out / "_journal.jsonl").exists())
            time.sleep(TRACKING_AFTER_S)
        else:
            assert _wait_for(proc, lambda: any(out.glob(".incoming-*"))), "ended before staging anything"
            time.sleep({"staging": 0.0, "writing": 0.08, "validating": 0.25}[moment])
        before = {p.name for p in out.glob("frames/*.parquet")}
        t_signal = time.time()
        os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
        _, err_bytes = proc.communicate(timeout=60)
        err = err_bytes.decode(errors="replace")
        assert proc.returncode in (CODES[sig], 0), (proc.returncode, err)
        for bad in ("Traceback", "stack trace", "SIGTERM received", "*** "):
            assert bad not in err, err
        if proc.returncode != 0:
            assert err.strip().splitlines()[-1].startswith("hdtf3d: "), err
        late = [p.name for p in out.glob("frames/*.parquet")
                if p.name not in before and p.stat().st_ctime > t_signal + RENAME_SLACK_S]  # fmt: skip
        assert not late, f"published after the signal: {late}"
        if out.exists():
            assert _leftovers(out) == [], _leftovers(out)
            if any(out.glob("frames/*.parquet")) and "track" in args:
                report = validate_dir(out)
                assert report.ok, report.problems
        deadline = time.monotonic() + 10
        while _marked_pids(mark) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _marked_pids(mark) == [], "processes left running"
    finally:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)


@pytest.fixture(scope="module", autouse=True)
def _demo_clip() -> None:
    if not DEMO_CLIP.is_file():
        pytest.skip("demo clip not present")


@pytest.mark.parametrize(("sig", "moment", "group"), [
    (signal.SIGINT, "staging", True),  # Ctrl-C in a terminal: the whole process group
    (signal.SIGTERM, "writing", False),
    (signal.SIGINT, "validating", False),
    (signal.SIGTERM, "tracking", False),
])  # fmt: skip
def test_track_signals(sig: signal.Signals, moment: str, group: bool, tmp_path: Path) -> None:
    out = tmp_path / "out"
    _run_and_signal(["track", str(DEMO_CLIP), "-o", str(out), "--end", "3", "--no-progress"], out, sig,
                    moment, group)  # fmt: skip


@pytest.mark.parametrize(("sig", "moment", "group"), [
    (signal.SIGINT, "tracking", True),
    (signal.SIGTERM, "tracking", False),
    (signal.SIGTERM, "writing", False),
])  # fmt: skip
def test_dataset_signals(sig: signal.Signals, moment: str, group: bool, tmp_path: Path) -> None:
    out = tmp_path / "out"
    _run_and_signal(["dataset", str(DEMO_CLIP), "-o", str(out), "--workers", "1"], out, sig, moment, group)
    if group:  # the next run finishes the job: the clip published, the folder valid
        done = subprocess.run([*CLI, "dataset", str(DEMO_CLIP), "-o", str(out), "--workers", "1"], cwd=ROOT,
                              capture_output=True, text=True, timeout=300)  # fmt: skip
        assert done.returncode == 0, done.stderr
        assert validate_dir(out).ok


def test_dataset_ray_sigterm(tmp_path: Path) -> None:
    """Ray's driver installs its own SIGTERM handler (exit 15 at once, clips left running): not ours."""
    pytest.importorskip("ray")
    out = tmp_path / "out"
    _run_and_signal(["dataset", str(DEMO_CLIP), "-o", str(out), "--workers", "1", "--backend", "ray"], out,
                    signal.SIGTERM, "staging", False)  # fmt: skip


def test_a_stopped_run_publishes_nothing_more(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A clip process of a ``dataset`` run whose parent got a signal (the stop marker exists; Ray's clip
    processes are not the parent's children, so they cannot be signalled in time) publishes nothing and
    leaves no staging behind; the next run's clean-up removes the marker."""
    from hdtf3d.interrupts import Interrupted
    from hdtf3d.shards.layout import STOP_MARKER_ENV, STOP_MARKER_NAME, ShardLayout
    from hdtf3d.shards.publish import publish_clip
    from pipelines.dataset_resume import remove_temp_leftovers
    from tests.shards.conftest import clip_columns, clip_metadata

    def write_shard(path: Path) -> None:  # a valid 8-frame shard, as the tracker would stage it
        from hdtf3d.shards.writer import ShardWriter

        called.append(path)
        with ShardWriter(path, clip_metadata("clip", 8, None)) as writer:
            writer.write_batch(clip_columns("clip", 8))

    out = tmp_path / "ds"
    out.mkdir()
    marker = out / STOP_MARKER_NAME
    monkeypatch.setenv(STOP_MARKER_ENV, str(marker))
    marker.touch()
    called: list[Path] = []
    with pytest.raises(Interrupted):
        publish_clip(out, "clip", None, write_shard)
    assert called, "the shard was written into staging before the check"
    assert not (out / "frames" / "clip.parquet").exists()
    assert sorted(p.name for p in out.iterdir()) == [STOP_MARKER_NAME]
    assert remove_temp_leftovers(ShardLayout.for_writing(out)) == [STOP_MARKER_NAME]
    assert not marker.exists()
    monkeypatch.delenv(STOP_MARKER_ENV)
    publish_clip(out, "clip", None, write_shard)  # without a marker (or outside a dataset run) it publishes
    assert (out / "frames" / "clip.parquet").is_file()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("delay_s", [0.1, 0.25, 0.5])
def test_signal_during_start_up(tmp_path: Path, sig: signal.Signals, delay_s: float) -> None:
    """While the CLI's modules import and click parses the options: still exit 130 / 143, one line, no
    traceback (hdtf3d.entry installs the handlers first), nothing written."""
    out = tmp_path / "out"
    t0 = time.monotonic()  # how long this machine, now, takes to reach the point where the handlers go in
    subprocess.run([sys.executable, "-c", "import hdtf3d.entry"], check=True, timeout=60)
    reach_s = time.monotonic() - t0
    if delay_s < 1.5 * reach_s:  # the signal would land in the interpreter's start-up, before hdtf3d's code
        pytest.skip(f"the interpreter takes {reach_s:.2f} s to import hdtf3d.entry here now (machine load)")
    proc = subprocess.Popen([*CLI, "track", str(DEMO_CLIP), "-o", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    try:
        time.sleep(delay_s)
        proc.send_signal(sig)
        _, err_bytes = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = err_bytes.decode(errors="replace")
    assert proc.returncode == CODES[sig], (proc.returncode, err)
    assert "Traceback" not in err and "SIGTERM received" not in err, err
    assert not list(out.glob("frames/*.parquet")) and not _leftovers(out)

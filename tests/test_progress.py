"""Progress: plain timed lines in logs (no \\r), stage names, frames/fps/ETA for clips; a bar on a TTY."""

from __future__ import annotations

import io

from hdtf3d.progress import Progress


def test_log_lines_stages_and_eta() -> None:
    out = io.StringIO()
    with Progress(100, "clip_a", tty=False, interval_s=0.0, stream=out) as bar:
        bar(40)  # the pipelines' progress(n) callback
        bar.stage("fit")
        bar.stage("fit")  # said once
        bar.update(60)
        bar.stage("write")
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert lines[0].startswith("clip_a: 40/100 frames (40%), ") and " fps, ETA " in lines[0]
    assert lines[1:] == ["clip_a: fit ...", lines[2], "clip_a: write ...", lines[4]]
    assert lines[2].startswith("clip_a: 100/100 frames (100%)") and "ETA" not in lines[2]
    assert lines[4].endswith(" s") and ", done in " in lines[4]


def test_clips_count_frames_and_quiet_modes() -> None:
    out = io.StringIO()
    bar = Progress(4, "dataset", unit="clip", tty=False, interval_s=0.0, stream=out)
    bar.update(1, frames=250)
    assert out.getvalue().startswith("dataset: 1/4 clips (25%), 250 frames, ") and "ETA" in out.getvalue()
    slow = io.StringIO()
    bar = Progress(4, "dataset", unit="clip", tty=False, interval_s=3600.0, stream=slow)
    bar.update(1, frames=10)
    assert slow.getvalue() == ""  # at most one line per interval
    off = io.StringIO()
    with Progress(10, "x", enabled=False, stream=off) as bar:
        bar(5)
        bar.stage("fit")
    assert off.getvalue() == ""
    tty = io.StringIO()
    with Progress(10, "x", tty=True, stream=tty) as bar:
        bar(10)
    assert "10/10" in tty.getvalue()  # tqdm's bar

"""StageTimer: time per stage, the caller told once per stage name, the crash-record hook told always."""

from __future__ import annotations

from hdtf3d import stage_timer
from hdtf3d.stage_timer import StageTimer


def test_each_stage_is_announced_once_and_timed_in_total() -> None:
    heard: list[str] = []
    entered: list[str] = []
    stage_timer.set_listener(entered.append)
    try:
        timer = StageTimer(on_stage=heard.append)
        for name in ("smooth", "fit", "smooth", "fit", "smooth", "write"):
            with timer(name):
                pass
    finally:
        stage_timer.set_listener(None)
    assert heard == ["smooth", "fit", "write"]
    assert entered == ["smooth", "fit", "smooth", "fit", "smooth", "write"]
    assert set(timer.seconds) == {"smooth", "fit", "write"} and all(s >= 0 for s in timer.seconds.values())

"""``--encoders auto|on|off`` (hdtf3d.encoders.choice): auto runs the encoders only on real weights."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdtf3d.assets.registry import AssetEntry, AssetSet
from hdtf3d.encoders.choice import ENCODER_ASSETS, choose_encoders, demo_closing_line, demo_warning


def _assets(encoder_demo: bool | None, face_demo: bool = True) -> AssetSet:
    """An asset set whose encoders are demo (True), real (False) or absent (None)."""
    def entry(asset_id: str, demo: bool) -> AssetEntry:
        return AssetEntry(asset_id, Path(f"/x/{asset_id}"), None, demo, "", "", "test", "")

    entries = {"face_model": entry("face_model", face_demo)}
    if encoder_demo is not None:
        entries.update({k: entry(k, encoder_demo) for k in ENCODER_ASSETS})
    return AssetSet(entries)


@pytest.mark.parametrize(("encoder_demo", "fit", "runs"), [
    (True, True, False),  # demo weights measure nothing: landmarks only
    (False, True, True),  # real weights: the paper's encoders run
    (None, True, False),  # none installed: landmarks only
    (True, False, True),  # --expression-fit off: only the encoders give the expression
])
def test_auto_runs_the_encoders_only_when_they_measure_something(encoder_demo: bool | None, fit: bool,
                                                                  runs: bool) -> None:
    choice = choose_encoders("auto", _assets(encoder_demo), fit)
    assert choice.run is runs and choice.requested == "auto"
    assert choice.reason.startswith(f"encoders: auto -> {'on' if runs else 'off'}")


def test_on_and_off_are_obeyed_whatever_the_weights() -> None:
    for demo in (True, False, None):
        assert choose_encoders("on", _assets(demo), True).run is True
        assert choose_encoders("off", _assets(demo), True).run is False
    with pytest.raises(ValueError, match="--encoders"):
        choose_encoders("maybe", _assets(True), True)


def test_closing_line_says_what_the_warning_says() -> None:
    """The last line of a demo run agrees with the stderr warning above it (issue 25)."""
    for ran in (True, False):
        warning, closing = demo_warning(ran), demo_closing_line(ran, expression_fit=True)
        assert "follow the real face" in warning and "follow the face" in closing
        assert ("NOT meaningful" in warning) is ran and ("NOT meaningful" in closing) is ran
        assert ("did not run" in warning) is not ran and ("were off" in closing) is not ran
    assert "NOT meaningful" in demo_closing_line(True, expression_fit=False)

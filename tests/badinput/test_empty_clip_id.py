"""``--clip-id ''`` is an empty clip id (exit 2, as the README's error table says), never "use the stem"."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.errors import EXIT_USAGE

DEMO_CLIP = Path(__file__).resolve().parents[2] / "demo" / "hdtf_RD_Radio34_000.mp4"


@pytest.mark.parametrize("as_json", [False, True])
def test_empty_clip_id_is_exit_2(tmp_path: Path, as_json: bool) -> None:
    if not DEMO_CLIP.is_file():
        pytest.skip("demo clip not present")
    out = tmp_path / "out"
    args = ["track", str(DEMO_CLIP), "-o", str(out), "--clip-id", "", *(["--json"] if as_json else [])]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == EXIT_USAGE, result.output
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("hdtf3d: error: ")]
    assert errors == [f"hdtf3d: error: {DEMO_CLIP}: clip id '' is empty"], result.stderr
    assert not out.exists()

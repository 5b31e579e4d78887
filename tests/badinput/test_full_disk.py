"""``track`` onto a full disk: a 64 KB tmpfs (needs root; skipped where mounting is not permitted).

The clip lengths make different writes fail: the wav (3 s of 16 kHz audio is 96 KB) or the shard
(0.5 s: the wav fits, the Parquet file does not). Each run must exit 6 with one
``hdtf3d: error: <file>: <reason>`` line, and leave no output folder it created (a folder the user
made stays, empty), no staging folder and no temp file, 0-byte or other.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.errors import EXIT_SHARD

DEMO_CLIP = Path(__file__).resolve().parents[2] / "demo" / "hdtf_RD_Radio34_000.mp4"


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    if not DEMO_CLIP.is_file():
        pytest.skip("demo clip not present")
    mount = tmp_path / "tiny"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount)],
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=False)


@pytest.mark.parametrize(("end", "failing"), [("3", ".wav"), ("0.5", ".parquet")])
@pytest.mark.parametrize("out_exists", [False, True])
def test_track_on_a_full_disk(tiny_disk: Path, end: str, failing: str, out_exists: bool) -> None:
    out = tiny_disk / "out"
    if out_exists:
        out.mkdir()
    args = ["track", str(DEMO_CLIP), "-o", str(out), "--end", end, "--no-progress"]
    result = CliRunner().invoke(main, args)
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("hdtf3d: error: ")]
    assert result.exit_code == EXIT_SHARD, result.stderr
    assert len(errors) == 1 and failing in errors[0] and "No space left on device" in errors[0], errors
    assert "Traceback" not in result.stderr
    left = sorted(str(p.relative_to(tiny_disk)) for p in tiny_disk.rglob("*"))
    assert left == (["out"] if out_exists else []), left

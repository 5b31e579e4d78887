"""Shared fixtures: paths to optional real media (skip cleanly when absent)."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

# Every cache a test fills (onnxruntime's and OpenVINO's compiled models, parity records, the code cache,
# the checksum memo) goes into a folder of this test session, never the user's ~/.cache/hdtf3d: a record
# left there by another version, or real assets installed there, cannot change a result, and nothing is
# left behind. Subprocesses inherit it; a test that needs a cache of its own still sets XDG_CACHE_HOME.
_SESSION_CACHE = tempfile.mkdtemp(prefix="hdtf3d-test-cache-")
os.environ["XDG_CACHE_HOME"] = _SESSION_CACHE
atexit.register(shutil.rmtree, _SESSION_CACHE, True)

# Every Ray cluster a test starts (tests/pipelines/test_dataset_ray.py) binds and talks on loopback only:
# Ray reads this before import and then uses 127.0.0.1 as every node's address instead of the machine's
# interface address. Worker processes inherit it.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

REPO = Path(__file__).resolve().parents[1]
SHARED_MEDIA = REPO.parent / "shared" / "media"
DEMO_CLIP = REPO / "demo" / "hdtf_RD_Radio34_000.mp4"


def shared_media(name: str) -> Path:
    """Path of a file in ../shared/media, or skip the test when it is absent."""
    path = SHARED_MEDIA / name
    if not path.exists():
        pytest.skip(f"{path} not present (optional test media)")
    return path


@pytest.fixture
def demo_clip() -> Path:
    """The committed HDTF demo clip (always present in the repo)."""
    assert DEMO_CLIP.exists(), f"{DEMO_CLIP} must be committed"
    return DEMO_CLIP

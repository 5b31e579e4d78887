"""Shared fixtures: paths to optional real media (skip cleanly when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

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

"""Extraction of MediaPipe's models from a wheel (a fake wheel with the real member names)."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from hdtf3d.assets.build_demo import BUNDLED
from hdtf3d.assets.mediapipe_wheel import WHEEL_MEMBERS, extract_models
from hdtf3d.assets.registry import BUNDLED_DIR, resolve_assets
from hdtf3d.errors import AssetError


def test_extract_models_from_wheel(tmp_path: Path) -> None:
    wheel = tmp_path / "mediapipe-0.10.21-cp311-cp311-manylinux_2_28_x86_64.whl"
    with zipfile.ZipFile(wheel, "w") as archive:
        for member in WHEEL_MEMBERS:
            archive.writestr(member, f"bytes of {member}")
        archive.writestr("mediapipe/python/other.py", "ignored")
    written = extract_models(wheel, tmp_path / "out")
    assert sorted(p.name for p in written) == sorted(WHEEL_MEMBERS.values())
    assert (tmp_path / "out" / "face_landmark.tflite").read_text().endswith("face_landmark.tflite")
    # every extracted file is one the bundled manifest lists
    bundled = {Path(file).name for file, *_ in BUNDLED.values()}
    assert set(WHEEL_MEMBERS.values()) - {"LICENSE"} <= bundled


def test_extract_rejects_incomplete_or_bad_wheels(tmp_path: Path) -> None:
    wheel = tmp_path / "w.whl"
    with zipfile.ZipFile(wheel, "w") as archive:
        archive.writestr("mediapipe/modules/face_landmark/face_landmark.tflite", "x")
    with pytest.raises(AssetError, match="wheel has no"):
        extract_models(wheel, tmp_path / "out")
    (tmp_path / "bad.whl").write_bytes(b"nope")
    with pytest.raises(AssetError, match="not a wheel"):
        extract_models(tmp_path / "bad.whl", tmp_path / "out")


def test_committed_bundled_assets_match_the_manifest(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A rebuilt demo file without a refreshed manifest fails here (fix: hdtf3d assets build-demo)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("HDTF3D_ASSETS", raising=False)
    found = resolve_assets()
    for asset_id, (file, *_rest) in BUNDLED.items():
        if (BUNDLED_DIR / file).is_file():
            assert found.path(asset_id) == (BUNDLED_DIR / file).resolve()

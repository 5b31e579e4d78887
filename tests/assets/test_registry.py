"""Asset resolution order, grouping, checksum verification (and its size/mtime cache)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from hdtf3d.assets.registry import ENV_VAR, read_manifest, resolve_assets, search_path, user_assets_dir
from hdtf3d.errors import AssetError

from .helpers import make_assets_dir


@pytest.fixture(autouse=True)
def isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv(ENV_VAR, raising=False)


def test_resolution_order(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cli = make_assets_dir(tmp_path / "cli", ids=("iris",), tag="cli")
    env = make_assets_dir(tmp_path / "env", ids=("iris", "face_mesh"), tag="env")
    cache = make_assets_dir(user_assets_dir(), ids=("iris", "face_mesh", "face_detector_full"), tag="cache")
    monkeypatch.setenv(ENV_VAR, str(env))
    found = resolve_assets(cli)
    labels = [label for label, _ in search_path(cli)]
    assert labels == ["--assets", f"${ENV_VAR}", "user cache", "bundled demo"]
    assert found.path("iris") == (cli / "iris.bin").resolve()
    assert found.path("face_mesh") == (env / "face_mesh.bin").resolve()
    assert found.path("face_detector_full") == (cache / "face_detector_full.bin").resolve()
    assert found.entries["face_detector_short"].source == "bundled demo"  # nothing else lists it
    assert found.describe()["iris"]["source"] == "--assets"
    assert not resolve_assets(cli).entries["iris"].demo


def test_bundled_demo_manifest_covers_every_asset_id() -> None:
    found = resolve_assets()
    assert found.any_demo
    assert set(found.entries) >= {"face_model", "encoder_coarse", "face_mesh", "iris", "face_detector_full"}
    assert found.entries["face_mesh"].demo is False and found.entries["face_model"].demo is True
    assert found.path("face_detector_short").name == "face_detection_short_range.tflite"  # sha256 verified


def test_missing_and_corrupt_assets_give_one_line_fix(tmp_path: Path) -> None:
    root = make_assets_dir(tmp_path / "a")
    (root / "iris.bin").write_bytes(b"tampered!")
    (root / "face_mesh.bin").unlink()
    found = resolve_assets(root)
    with pytest.raises(AssetError, match=r"iris.bin: asset 'iris' is corrupt .*; fix: hdtf3d assets"):
        found.path("iris")
    with pytest.raises(AssetError, match=r"face_mesh.bin: asset 'face_mesh' is missing; fix: "):
        found.path("face_mesh")
    problems = found.check()
    assert problems["iris"] and problems["face_mesh"] and problems["face_model"] is None
    assert all("\n" not in p for p in problems.values() if p)


def test_unbuilt_demo_encoders_say_how_to_build(tmp_path: Path) -> None:
    import json

    root = make_assets_dir(tmp_path / "d", ids=("face_model",))
    manifest = json.loads((root / "manifest.json").read_text())
    entry = {"file": "encoders/x.onnx", "sha256_in": "encoders/manifest.json", "demo": True,
             "fix": "hdtf3d assets build-demo --encoders-only"}  # fmt: skip
    manifest["assets"]["encoder_coarse"] = entry
    manifest["assets"]["encoder_expression"] = dict(entry, file="encoders/y.onnx")
    manifest["assets"]["mediapipe_embedding"] = manifest["assets"]["face_model"]
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(AssetError, match="missing; fix: hdtf3d assets build-demo --encoders-only"):
        resolve_assets(root).path("encoder_coarse")
    assert read_manifest(root)["encoder_coarse"]["sha256"] is None


def test_group_members_must_come_from_one_folder(tmp_path: Path) -> None:
    root = make_assets_dir(tmp_path / "half", ids=("face_model",))  # FLAME without its embedding
    found = resolve_assets(root)
    for asset_id in ("face_model", "mediapipe_embedding"):
        with pytest.raises(AssetError, match=r"one folder\); fix: hdtf3d assets install-flame"):
            found.path(asset_id)


def test_bad_manifests(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(AssetError, match="no asset manifest here"):
        resolve_assets(tmp_path / "empty")
    (tmp_path / "empty" / "manifest.json").write_text("{not json")
    with pytest.raises(AssetError, match="unreadable asset manifest"):
        resolve_assets(tmp_path / "empty")
    (tmp_path / "empty" / "manifest.json").write_text('{"format": "other"}')
    with pytest.raises(AssetError, match="not an hdtf3d asset manifest"):
        resolve_assets(tmp_path / "empty")
    fmt = json.loads((make_assets_dir(tmp_path / "ok") / "manifest.json").read_text())["format"]
    (tmp_path / "empty" / "manifest.json").write_text(json.dumps({"format": fmt, "assets": [{"file": "x"}]}))
    with pytest.raises(AssetError, match="'assets' must be an object .* not a list"):
        resolve_assets(tmp_path / "empty")


def test_verification_is_cached_by_size_and_mtime(tmp_path: Path) -> None:
    root = make_assets_dir(tmp_path / "c")
    file = root / "iris.bin"
    resolve_assets(root).path("iris")
    stat = file.stat()
    file.write_bytes(b"irix")  # same size, different bytes; restore the mtime -> the memo is trusted
    os.utime(file, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert resolve_assets(root).path("iris") == file.resolve()
    os.utime(file, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # touched -> re-hashed -> caught
    with pytest.raises(AssetError, match="corrupt"):
        resolve_assets(root).path("iris")


NO_HOME_RUNNER = (  # the console script in a process where HOME is unset and pwd knows no entry for the uid
    "import pwd, sys\n"
    "def no_entry(uid):\n    raise KeyError(f'getpwuid(): uid not found: {uid}')\n"
    "pwd.getpwuid = no_entry\n"
    "sys.argv = ['hdtf3d'] + sys.argv[1:]\n"
    "from hdtf3d.entry import run\n"
    "run()\n"
)


def test_no_home_directory_is_one_line_naming_the_fix_and_help_still_works(tmp_path: Path) -> None:
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("HOME", "XDG_CACHE_HOME")}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2])

    def hdtf3d(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-c", NO_HOME_RUNNER, *args], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300)

    for args in (["--help"], ["assets", "--help"], ["assets", "install-flame", "--help"]):
        res = hdtf3d(*args)
        assert res.returncode == 0 and "Usage:" in res.stdout, res.stderr
    res = hdtf3d("assets", "list")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "$HOME: no home directory for the user cache" in res.stderr
    assert "set XDG_CACHE_HOME or HOME" in res.stderr
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")  # XDG_CACHE_HOME alone is enough
    assert hdtf3d("assets", "list").returncode == 0

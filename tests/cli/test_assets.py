"""``hdtf3d assets list/check/install-flame/export-emoca`` through click's CliRunner."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from hdtf3d.assets.registry import BUNDLED_DIR, ENV_VAR, resolve_assets
from hdtf3d.cli import main
from hdtf3d.errors import EXIT_ASSET
from tests.assets.helpers import make_assets_dir


@pytest.fixture(autouse=True)
def isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv(ENV_VAR, raising=False)


def test_list_json_reports_sources_and_demo_flags(tmp_path: Path) -> None:
    root = make_assets_dir(tmp_path / "a", ids=("iris",))
    result = CliRunner().invoke(main, ["assets", "list", "--assets", str(root), "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["assets"]["iris"]["source"] == "--assets" and report["assets"]["iris"]["demo"] is False
    assert report["assets"]["face_model"]["source"] == "bundled demo" and report["any_demo"] is True


def test_check_ok_and_corrupt(tmp_path: Path) -> None:
    root = make_assets_dir(tmp_path / "a")
    ok = CliRunner().invoke(main, ["assets", "check", "--assets", str(root)])
    assert ok.exit_code == 0, ok.output
    assert "8/8 assets ok" in ok.output
    (root / "face_mesh.bin").write_bytes(b"corrupted")
    bad = CliRunner().invoke(main, ["assets", "check", "--assets", str(root), "--json"])
    assert bad.exit_code == EXIT_ASSET
    report = json.loads(bad.stdout)
    assert report["ok"] is False and list(report["problems"]) == ["face_mesh"]
    assert "fix: " in report["problems"]["face_mesh"]


def test_help_texts_teach() -> None:
    for command in ("list", "check", "install-flame", "export-emoca", "build-demo"):
        result = CliRunner().invoke(main, ["assets", command, "--help"])
        assert result.exit_code == 0 and "Exit codes" in result.output, command


def test_install_flame_copies_validates_and_resolves(tmp_path: Path) -> None:
    model = BUNDLED_DIR / "face_model" / "demo_face_model.npz"
    embedding = BUNDLED_DIR / "face_model" / "demo_mediapipe_embedding.npz"
    if not model.is_file():
        pytest.skip("demo face model not built yet")
    to = tmp_path / "inst"
    result = CliRunner().invoke(main, ["assets", "install-flame", str(model), "--embedding", str(embedding),
                                       "--to", str(to)])  # fmt: skip
    assert result.exit_code == 0, result.output
    found = resolve_assets(to)
    assert found.path("face_model") == (to / "flame" / model.name).resolve()
    assert found.entries["mediapipe_embedding"].source == "--assets"
    no_emb = CliRunner().invoke(main, ["assets", "install-flame", str(model), "--to", str(tmp_path / "x")])
    assert no_emb.exit_code == EXIT_ASSET and "--embedding" in no_emb.output
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"junk")
    bad = CliRunner().invoke(main, ["assets", "install-flame", str(junk), "--embedding", str(embedding)])
    assert bad.exit_code == EXIT_ASSET and "junk.npz" in bad.output

"""hdtf3d migrate: a v1 folder becomes a valid, byte-deterministic v2 folder with the same values."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.errors import ShardError
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import MANIFEST_NAME, load_manifest
from hdtf3d.shards.migrate import migrate_dir
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_dir


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_migrate_v1_folder(v1_dir: Path, tmp_path: Path) -> None:
    doc = json.loads((v1_dir / MANIFEST_NAME).read_text())
    doc["split"] = {"seed": 3, "test_speakers": ["clip_b"]}  # top-level keys carry over
    (v1_dir / MANIFEST_NAME).write_text(json.dumps(doc))
    assert validate_dir(v1_dir).ok
    out = tmp_path / "v2"
    result = CliRunner().invoke(main, ["migrate", str(v1_dir), "-o", str(out), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output) == {
        "ok": True, "source": str(v1_dir), "output": str(out), "clips": 2, "frames": 70
    }  # fmt: skip
    assert validate_dir(out).ok, [str(p) for p in validate_dir(out).problems]
    assert sorted(_tree(out)) == [
        "README.md", "_manifest.json", "audio/clip_a.wav", "frames/clip_a.parquet", "frames/clip_b.parquet"
    ]  # fmt: skip
    manifest = load_manifest(out)
    assert manifest["schema_version"] == 2 and manifest["split"] == doc["split"]
    assert {c: e["split"] for c, e in manifest["clips"].items()} == {"clip_a": "train", "clip_b": "test"}
    layout_old, layout_new = ShardLayout.of(v1_dir), ShardLayout.of(out)
    assert layout_new.wav("clip_a").read_bytes() == layout_old.wav("clip_a").read_bytes()
    for clip in ("clip_a", "clip_b"):
        old, new = read_shard(layout_old.shard(clip)), read_shard(layout_new.shard(clip))
        assert new.schema.version == 2 and new.metadata["migrated_from"]["schema_version"] == 1
        assert {k: v for k, v in new.metadata.items() if k not in ("schema_version", "migrated_from")} == {
            k: v for k, v in old.metadata.items() if k != "schema_version"
        }
        for name in old.table.column_names:
            a, b = old.array(name), new.array(name)
            if a.dtype == object:
                assert list(a) == list(b)
            else:  # the same bits (NaN where NaN), reshaped
                np.testing.assert_array_equal(a.reshape(len(a), -1), b.reshape(len(b), -1))
        assert new.array("light_sh").shape == (len(new.array("light_sh")), 9, 3)
    again = tmp_path / "again"
    migrate_dir(v1_dir, again)
    assert _tree(again) == _tree(out)  # byte-deterministic


def test_migrate_refuses_bad_input(v1_dir: Path, v2_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ShardError, match="not a version-1 folder"):
        migrate_dir(v2_dir, tmp_path / "x")
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("x")
    with pytest.raises(ShardError, match="not empty"):
        migrate_dir(v1_dir, busy)
    ShardLayout.of(v1_dir).wav("clip_a").unlink()  # a broken v1 folder is not carried over
    result = CliRunner().invoke(main, ["migrate", str(v1_dir), "-o", str(tmp_path / "y")])
    assert result.exit_code == 6 and "fix the v1 folder first" in result.output
    assert not (tmp_path / "y").exists() and not list(tmp_path.glob(".y.*"))


def test_migrate_restates_the_tracking_config_hash(tmp_path: Path, factory: Any) -> None:
    """Same config + assets after migrate: the v2 hash a fresh run computes, so a resumed run skips."""
    from dataclasses import asdict

    from hdtf3d import __version__
    from hdtf3d.assets.registry import resolve_assets
    from hdtf3d.shards.config_hash import config_hash_of
    from pipelines.track import TrackConfig, config_hash, resolved_config

    config, assets = TrackConfig(), resolve_assets()
    stored = resolved_config(config, assets)  # as track stores it (precision resolved)
    footer_config = json.loads(json.dumps(asdict(stored), default=str))
    shas = {k: v["sha256"] for k, v in assets.describe().items()}
    assert config_hash(config, assets) == config_hash_of(footer_config, shas, 2, __version__)

    src = tmp_path / "v1"
    src.mkdir()
    meta = factory.clip_metadata("clip_a", 40, None)
    meta.update(config=footer_config, assets={k: {"sha256": s} for k, s in shas.items()},
                hdtf3d_version=__version__, config_hash=config_hash_of(footer_config, shas, 1, __version__))
    factory.write_clip(src, "clip_a", 40, False, "train", version=1, metadata=meta)
    other = factory.clip_metadata("clip_b", 30, None)  # a hash not made from its footer: kept as it is
    factory.write_clip(src, "clip_b", 30, False, "test", seed=1, version=1, metadata=other)
    migrate_dir(src, tmp_path / "v2")
    layout = ShardLayout.of(tmp_path / "v2")
    new = read_shard(layout.shard("clip_a")).metadata
    assert new["config_hash"] == config_hash(config, assets)
    assert new["migrated_from"]["config_hash"] == meta["config_hash"] != new["config_hash"]
    assert read_shard(layout.shard("clip_b")).metadata["config_hash"] == other["config_hash"] == "abc123"
    assert load_manifest(tmp_path / "v2")["clips"]["clip_a"]["config_hash"] == new["config_hash"]


def test_writers_refuse_a_v1_folder_and_name_migrate(v1_dir: Path) -> None:
    """track and dataset never mix layouts: a v1 folder is refused before any work, untouched."""
    demo = Path(__file__).resolve().parents[2] / "demo" / "hdtf_RD_Radio34_000.mp4"
    before = _tree(v1_dir)
    for args in (["track", str(demo)], ["dataset", str(demo)]):
        result = CliRunner().invoke(main, [*args, "-o", str(v1_dir), "--json"])
        doc = json.loads(result.stdout[result.stdout.index("{"):])
        assert result.exit_code == 6 and doc["ok"] is False and "hdtf3d migrate" in doc["error"], args
    assert _tree(v1_dir) == before

"""Tiny asset folders with valid manifests (fake bytes: the registry never parses the files)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from hdtf3d.assets.registry import ASSET_IDS, MANIFEST_FORMAT


def make_assets_dir(root: Path, ids: tuple[str, ...] = ASSET_IDS, demo: bool = False, tag: str = "") -> Path:
    """``root`` with one small file per asset id and a manifest listing them with their sha256."""
    root.mkdir(parents=True, exist_ok=True)
    assets = {}
    for asset_id in ids:
        data = f"{asset_id}{tag}".encode()
        (root / f"{asset_id}.bin").write_bytes(data)
        assets[asset_id] = {"file": f"{asset_id}.bin", "sha256": hashlib.sha256(data).hexdigest(),
                            "demo": demo, "licence": "test", "description": f"test {asset_id}"}  # fmt: skip
    (root / "manifest.json").write_text(json.dumps({"format": MANIFEST_FORMAT, "assets": assets}))
    return root

"""The shard's ``config_hash``: one definition, used by tracking and by ``hdtf3d migrate``.

``sha256`` (first 16 hex digits) over the tracking config as JSON, the asset checksums, the schema version
and the hdtf3d version. Computed from the footer's ``config`` (the config as JSON) it gives the same value
as from the ``TrackConfig`` itself, so ``migrate`` can restate a v1 shard's hash for schema v2 and a
rerun of ``hdtf3d dataset`` on the migrated folder skips the clips whose config and assets are unchanged.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any


def config_hash_of(
    config: Any, asset_sha256: dict[str, Any], schema_version: int, hdtf3d_version: str
) -> str:
    """The hash of ``config`` (a dataclass ``asdict`` or its JSON), ``{asset_id: sha256}`` and versions."""
    payload = {
        "config": config,
        "assets": dict(sorted(asset_sha256.items())),
        "schema": int(schema_version),
        "hdtf3d": str(hdtf3d_version),
    }
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def restated_hash(meta: dict[str, Any], schema_version: int) -> str | None:
    """The footer's ``config_hash`` restated for ``schema_version``, or None when the footer's hash was
    not made by :func:`config_hash_of` from its own ``config``/``assets``/versions (then it is kept)."""
    config, assets, version = meta.get("config"), meta.get("assets"), meta.get("hdtf3d_version")
    old_schema = meta.get("schema_version")
    if not (isinstance(config, dict) and isinstance(assets, dict) and isinstance(old_schema, int)):
        return None
    shas = {k: v.get("sha256") for k, v in assets.items() if isinstance(v, dict)}
    if len(shas) != len(assets) or config_hash_of(config, shas, old_schema, str(version)) != meta.get(
        "config_hash"
    ):
        return None
    return config_hash_of(config, shas, schema_version, str(version))

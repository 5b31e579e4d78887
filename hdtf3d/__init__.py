"""hdtf3d: talking-head videos -> per-frame FLAME parameter shards (the HDTF-3D pipeline).

``from hdtf3d import read_shard`` is the light way to read a shard (pyarrow + numpy; the tracking and
training stacks, torch included, are imported only by the commands that need them).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

__all__ = ["Shard", "ShardLayout", "__version__", "read_shard"]

if TYPE_CHECKING:
    from hdtf3d.shards.layout import ShardLayout
    from hdtf3d.shards.reader import Shard, read_shard

_LAZY = {
    "read_shard": "hdtf3d.shards.reader",
    "Shard": "hdtf3d.shards.reader",
    "ShardLayout": "hdtf3d.shards.layout",
}


def __getattr__(name: str) -> Any:
    """Re-exports loaded on first use, so ``import hdtf3d`` (and the CLI's start-up) stays instant."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hdtf3d' has no attribute {name!r}")

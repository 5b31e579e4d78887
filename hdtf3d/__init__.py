"""hdtf3d: talking-head videos -> per-frame FLAME parameter shards (the HDTF-3D pipeline)."""

__version__ = "0.1.0"

"""The versioned on-disk data contract of hdtf3d shards.

`frame.v<N>.json` is the single source of truth for shard columns, their types and fixed sizes;
`hdtf3d.shards.schema` loads it. See CHANGELOG.md for how versions differ.
"""

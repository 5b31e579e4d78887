"""Export a dataset folder to the layouts third-party audio-driven trainers read (``hdtf3d export``).

- :mod:`hdtf3d.export.resample`: shard rows -> a constant target fps (rotations by Slerp) and the
  split of a clip at unusable frames;
- :mod:`hdtf3d.export.layouts`: what each layout stores (VOCASET-style vertices, FLAME parameters).

The I/O (reading shards, cutting wavs, writing files) is in :mod:`pipelines.export`.
"""

"""I/O and wiring around the hdtf3d stages: one clip (``track``), many clips (``dataset``), HDTF annotations
(``hdtf``), INPUT expansion (``inputs``) and the train/test split (``split``).

Importing this package is cheap; heavy runtimes load only when a clip is tracked.
"""

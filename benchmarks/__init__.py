"""hdtf3d benchmarks (``make bench`` = ``python -m benchmarks.run``); never run inside the test suite.

Families (``--only NAME``): ``fitting`` (camera fit ms/frame, RTS smoother on 10k x 300), ``stages``
(per-stage ms/frame at 512^2 and 720p), ``encoder_ratio`` (track fps / encoder-only fps),
``baseline`` (track vs a per-frame unbatched pipeline), ``dataset`` (1 vs 2 workers), ``memory``
(peak RSS, short vs long input). Every printed figure is a ratio or a per-frame cost measured in
the same run; results go to stdout (Markdown) and ``benchmarks/results/latest.json``.
"""

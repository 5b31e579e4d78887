"""Face-presence logits on moving animal faces: ``python scripts/animal_pan_logits.py IMAGE...``.

Each photo becomes a 40-frame video (a slow zoom, a pan and a rocking rotation of ±4°, each frame a
similarity warp) tracked frame to frame with the plausibility check off, so the raw logits are seen; one
line per photo: frames with a face, the logit's maximum and median. docs/in-the-wild.md ran it on the
photos of ``scripts/animal_faces.py`` and LivePortrait's other animal examples.
"""

from __future__ import annotations

import sys
from pathlib import Path

import av
import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hdtf3d.perception import FaceTracker, PerceptionConfig, PerceptionModels, PlausibilityConfig  # noqa: E402
from hdtf3d.types import FrameBatch  # noqa: E402

FRAMES = 40


def pan_logits(tracker: FaceTracker, image: Path) -> np.ndarray:
    """(FRAMES,) logits of the tracked face (NaN where none)."""
    with av.open(str(image)) as src:
        rgb = next(src.decode(video=0)).to_ndarray(format="rgb24")
    h, w = rgb.shape[:2]
    tracker.reset()
    out = np.full(FRAMES, np.nan)
    for k in range(FRAMES):
        m = cv2.getRotationMatrix2D((w / 2, h / 2), 4.0 * np.sin(k / 4), 1.0 + 0.005 * k)
        m[0, 2] += 1.5 * k
        frame = cv2.warpAffine(rgb, m, (w, h), borderMode=cv2.BORDER_REFLECT)
        track = tracker.run(FrameBatch(frame[None], np.zeros(1), np.zeros(1, np.int64)))
        if track.found[0] and track.presence_logit is not None:
            out[k] = float(track.presence_logit[0])
    return out


def main(argv: list[str]) -> int:
    config = PerceptionConfig(plausibility=PlausibilityConfig(enabled=False))
    tracker = FaceTracker(PerceptionModels.bundled(1), config)
    for image in map(Path, argv):
        logits = pan_logits(tracker, image)
        found = logits[np.isfinite(logits)]
        stats = f"max {found.max():.2f} median {np.median(found):.2f}" if found.size else "no face"
        print(f"{image.name:34s} face in {found.size:2d}/{FRAMES} frames, logit {stats}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

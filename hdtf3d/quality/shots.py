"""Shot boundaries (hard cuts) of a clip, from the image change between frames and jumps of the face.

Two consecutive frames of one shot look alike: their colour histograms and small grey thumbnails barely
change, and the face moves a little. At a cut both change at once. Per frame the stage keeps a small
signature (:func:`frame_signature`, computed in the frame loop: a 4 x 4 x 4 RGB histogram and a 16 x 16
grey thumbnail, 320 floats), and :func:`find_cuts` scores every frame transition ``i-1 -> i``:

* ``change``: half the L1 distance of the histograms (0 same colours, 1 disjoint) plus the mean absolute
  difference of the thumbnails (0-1), over 2;
* a transition is a cut when its change is at least ``min_change`` and ``ratio`` times the median change
  of the ``window`` transitions around it (so a shaky hand-held shot with large frame-to-frame change does
  not cut everywhere), and it is the largest change within ``±suppress`` transitions;
* a face that jumps by more than ``face_jump`` face widths between two frames with a face (box centre,
  or the width itself changing by that factor) while the image change is at least ``min_change_face``
  is a cut too: the same studio, another camera or speaker.

Gradual transitions (dissolves, fades) are not detected; a flash or a very fast pan may be taken for a cut
(each side then becomes its own shot: harmless for the smoother and the clip shape).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SIGNATURE_SIZE = 4 * 4 * 4 + 16 * 16  #: floats per frame: RGB histogram, then grey thumbnail


@dataclass(frozen=True)
class ShotConfig:
    """How cuts are found (module doc)."""

    min_change: float = 0.12  #: smallest image change (0-1) that can be a cut
    ratio: float = 4.0  #: a cut's change over the median change around it
    window: int = 12  #: transitions on each side for that median
    suppress: int = 2  #: a cut is the largest change within ± this many transitions
    face_jump: float = 0.3  #: face box centre/size jump, in face widths, that marks a cut...
    min_change_face: float = 0.05  #: ...when the image changes at least this much as well
    min_shot_frames: int = 1  #: shots shorter than this are merged into the previous one


@dataclass(frozen=True)
class Shots:
    """The shots of one clip."""

    cuts: tuple[int, ...]  #: first frame of every shot after the first (sorted)
    shot_index: np.ndarray  #: (N,) int32: 0 for the first shot, +1 at every cut
    change: np.ndarray  #: (N,) float32: image change from the previous frame (0 at frame 0)

    def bounds(self) -> list[tuple[int, int]]:
        """(start, stop) frame ranges of the shots, in order."""
        edges = [0, *self.cuts, len(self.shot_index)]
        return list(zip(edges[:-1], edges[1:], strict=True))


class CutWatch:
    """The frame loop's causal guess of a cut, so that the tracker detects the new shot's face afresh
    instead of tracking it on from the old shot's landmarks (``pipelines.track_frames``).

    :meth:`update` takes each batch's signatures in order and returns the indices (in the batch) of frames
    whose image change from the previous frame is at least ``min_change`` and ``ratio`` times the median
    of the ``window`` changes before it (only those: the future is not seen yet). :func:`find_cuts`, run
    on the whole clip afterwards, decides the cuts; a guess it does not confirm costs one detection."""

    def __init__(self, config: ShotConfig | None = None) -> None:
        self.config = config or ShotConfig()
        self._last: np.ndarray | None = None  # the previous frame's signature
        self._history: list[float] = []  # the last `window` changes

    def update(self, signatures: np.ndarray) -> list[int]:
        """signatures: (B, SIGNATURE_SIZE) of the next B frames -> indices of likely cuts among them."""
        cfg, out = self.config, []
        for i, sig in enumerate(np.asarray(signatures, np.float32)):
            if self._last is not None:
                change = float(image_change(np.stack([self._last, sig]))[1])
                typical = float(np.median(self._history)) if self._history else 0.0
                if change >= cfg.min_change and change >= cfg.ratio * typical:
                    out.append(i)
                self._history = [*self._history, change][-cfg.window :]
            self._last = sig
        return out


def frame_signature(images: np.ndarray) -> np.ndarray:
    """Per-frame signature. images: (B, H, W, 3) uint8 RGB -> (B, SIGNATURE_SIZE) float32.

    The histogram is over a 64 x 64 resize (nearest, every pixel weighted alike) and sums to 1; the
    thumbnail is the 16 x 16 block-mean grey level in [0, 1]."""
    imgs = np.asarray(images)
    b, h, w, _ = imgs.shape
    rows = (np.arange(64) * h) // 64
    cols = (np.arange(64) * w) // 64
    small = imgs[:, rows][:, :, cols].astype(np.int32)  # (B, 64, 64, 3)
    bins = (small[..., 0] >> 6) * 16 + (small[..., 1] >> 6) * 4 + (small[..., 2] >> 6)  # (B, 64, 64)
    hist = np.stack([np.bincount(x.ravel(), minlength=64) for x in bins]).astype(np.float32) / (64 * 64)
    grey = small @ np.array([299, 587, 114], np.int32)  # (B, 64, 64), x1000
    thumb = grey.reshape(b, 16, 4, 16, 4).mean(axis=(2, 4)) / (255.0 * 1000.0)
    return np.concatenate([hist, thumb.reshape(b, 256).astype(np.float32)], axis=1)


def image_change(signatures: np.ndarray) -> np.ndarray:
    """Change from the previous frame. signatures: (N, SIGNATURE_SIZE) -> (N,) float32, 0 at frame 0."""
    sig = np.asarray(signatures, np.float64)
    change = np.zeros(len(sig), np.float32)
    if len(sig) > 1:
        hist = 0.5 * np.abs(np.diff(sig[:, :64], axis=0)).sum(axis=1)
        thumb = np.abs(np.diff(sig[:, 64:], axis=0)).mean(axis=1)
        change[1:] = (0.5 * (hist + thumb)).astype(np.float32)
    return change


def face_jumps(landmarks_px: np.ndarray, face_found: np.ndarray) -> np.ndarray:
    """Face jump from the previous frame, in face widths (box centre move, or the width changing by that
    factor). landmarks_px: (N, 478, 2), face_found: (N,) -> (N,) float32; 0 where either frame has no face."""
    lm = np.asarray(landmarks_px, np.float64)
    found = np.asarray(face_found, bool) & np.isfinite(lm).all(axis=(1, 2))
    jumps = np.zeros(len(lm), np.float32)
    if len(lm) < 2:
        return jumps
    safe = np.where(found[:, None, None], lm, 0.0)
    lo, hi = safe.min(axis=1), safe.max(axis=1)
    centre, width = 0.5 * (lo + hi), np.maximum(hi[:, 0] - lo[:, 0], 1e-6)
    move = np.linalg.norm(np.diff(centre, axis=0), axis=1) / np.maximum(width[1:], width[:-1])
    scale = np.abs(np.log(width[1:] / width[:-1]))  # log ratio ~ relative size change
    both = found[1:] & found[:-1]
    jumps[1:] = np.where(both, np.maximum(move, np.expm1(scale)), 0.0).astype(np.float32)
    return jumps


def find_cuts(signatures: np.ndarray, landmarks_px: np.ndarray, face_found: np.ndarray,
              config: ShotConfig | None = None) -> Shots:
    """The clip's shots (module doc). signatures: (N, SIGNATURE_SIZE); landmarks_px: (N, 478, 2);
    face_found: (N,) bool."""
    config = config or ShotConfig()
    change = image_change(signatures)
    jump = face_jumps(landmarks_px, face_found)
    n = len(change)
    candidates: list[int] = []
    for i in range(1, n):
        lo, hi = max(1, i - config.window), min(n, i + config.window + 1)
        around = np.concatenate([change[lo:i], change[i + 1:hi]])
        typical = float(np.median(around)) if around.size else 0.0
        image_cut = change[i] >= config.min_change and change[i] >= config.ratio * typical
        face_cut = jump[i] >= config.face_jump and change[i] >= config.min_change_face
        local = change[max(1, i - config.suppress):i + config.suppress + 1].max()
        if (image_cut and change[i] >= local) or face_cut:
            candidates.append(i)
    cuts: list[int] = []
    for i in candidates:  # one cut per burst, at least min_shot_frames apart
        if cuts and i - cuts[-1] < max(config.min_shot_frames, config.suppress + 1):
            if change[i] > change[cuts[-1]]:
                cuts[-1] = i
            continue
        cuts.append(i)
    shot_index = np.zeros(n, np.int32)
    for c in cuts:
        shot_index[c:] += 1
    return Shots(tuple(cuts), shot_index, change)

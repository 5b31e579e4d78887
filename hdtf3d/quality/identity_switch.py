"""Identity switches inside a shot: another person takes over while the camera and framing stay.

The image-change cut detector (:mod:`hdtf3d.quality.shots`) misses a switch between two people filmed alike
(same studio, same framing: MEAD's green screen). What changes then is the *geometry* of the face, the
proportions of eyes, nose, cheeks and face outline, and it changes at once, where a head turn changes the
projected geometry gradually and in step with the pose.

* Descriptor (:func:`geometry_descriptor`): per frame with a face, the :data:`RIGID` landmarks (eye
  corners, nose, cheeks, temples, forehead: points that speech and expressions barely move; lips, jaw
  line, brows and eyelids left out) are fitted by an affine camera (2 x 4, linear least squares) to the
  same points of MediaPipe's canonical face (:data:`CANONICAL`, cm). The residual, divided by the
  camera's scale, is what a rigid mean face under any head pose cannot explain: the person's own
  proportions, in cm (2K numbers). The camera's depth column gives the pose (2 numbers, ~ yaw, pitch).
* Step test (:func:`step_scores`): at every position ``t`` of the frames with a face, the ``2 window``
  descriptors around it are regressed on [1, pose, step at t]; the step's size (RMS over the
  descriptor, cm) over the median absolute residual of that regression is the score. The pose terms
  absorb what turning the head does to the descriptor; a new person is a step.
* A switch is a position whose score is at least ``min_score`` and step at least ``min_distance`` cm,
  the largest score within ±``window``. Both sides need ``window`` face frames (a switch in the first or
  last ``window`` face frames of a shot is not found).

Thresholds and what they find on real clips: docs/in-the-wild.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: landmarks that move little with speech and expression (MediaPipe 478 ids): eye corners, nose bridge,
#: tip and wings, cheeks, temples and face outline above the mouth, forehead
RIGID = (
    33, 133, 362, 263,  # eye corners
    168, 6, 197, 195, 5, 4, 1, 2, 98, 327, 48, 278, 64, 294,  # nose: bridge to tip, wings
    116, 345, 123, 352, 50, 280, 205, 425,  # cheeks
    127, 356, 234, 454, 93, 323, 162, 389,  # temples and face outline above the mouth
    10, 109, 338, 67, 297, 151,  # forehead
)  # fmt: skip

#: the RIGID points of MediaPipe's canonical face model (canonical_face_model.obj, Apache-2.0), cm:
#: x to the subject's left, y up, z out of the face
CANONICAL = np.array([
    (-4.4459, 2.6640, 3.1734),
    (-1.8564, 2.5852, 3.7579),
    (1.8564, 2.5852, 3.7579),
    (4.4459, 2.6640, 3.1734),
    (0.0000, 3.2710, 5.2360),
    (0.0000, 2.4733, 5.7886),
    (0.0000, 1.7284, 6.3167),
    (0.0000, 1.0594, 6.7746),
    (0.0000, 0.3657, 7.2429),
    (0.0000, -0.4632, 7.5866),
    (0.0000, -1.1269, 7.4756),
    (0.0000, -2.0890, 6.0583),
    (-1.4056, -1.7142, 5.2411),
    (1.4056, -1.7142, 5.2411),
    (-1.6086, -0.9425, 5.8142),
    (1.6086, -0.9425, 5.8142),
    (-1.5923, -1.2577, 5.4569),
    (1.5923, -1.2577, 5.4569),
    (-6.4652, 0.9371, 1.6899),
    (6.4652, 0.9371, 1.6899),
    (-6.3381, -0.5293, 1.8812),
    (6.3381, -0.5293, 1.8812),
    (-4.7655, -0.7016, 3.5346),
    (4.7655, -0.7016, 3.5346),
    (-3.8329, -1.5373, 4.1377),
    (3.8329, -1.5373, 4.1377),
    (-7.7431, 2.3650, -2.0052),
    (7.7431, 2.3650, -2.0052),
    (-7.6642, 0.6731, -2.4359),
    (7.6642, 0.6731, -2.4359),
    (-7.5422, -1.0493, -2.4313),
    (7.5422, -1.0493, -2.4313),
    (-7.5558, 4.1068, -0.9919),
    (7.5558, 4.1068, -0.9919),
    (0.0000, 8.2618, 4.4815),
    (-1.8914, 8.2364, 4.2750),
    (1.8914, 8.2364, 4.2750),
    (-3.5240, 8.0060, 3.7292),
    (3.5240, 8.0060, 3.7292),
    (0.0000, 6.5454, 5.0273)
])  # fmt: skip


@dataclass(frozen=True)
class IdentitySwitchConfig:
    """How identity switches are found (module doc)."""

    enabled: bool = True  #: look for identity switches at all
    window: int = 10  #: face frames on each side of a candidate switch
    min_score: float = 24.0  #: step over the median absolute residual of the window's regression
    min_distance: float = 0.03  #: step, cm of the canonical face (RMS over the rigid points)


@dataclass(frozen=True)
class IdentitySwitch:
    """One switch: the first frame of the new person, its score and step (module doc)."""

    frame: int  #: index into the frames given
    score: float  #: step over the median absolute residual
    distance: float  #: step, cm (RMS over the rigid points)


def geometry_descriptor(landmarks_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose-normalised rigid geometry of frames that all have a face (module doc).

    landmarks_px: (M, 478, 2) finite pixels -> (descriptor (M, 2K) float64 cm, pose (M, 2) float64)."""
    pts = np.asarray(landmarks_px, np.float64)[:, RIGID]  # (M, K, 2)
    canon = CANONICAL - CANONICAL.mean(axis=0)
    design = np.concatenate([canon, np.ones((len(canon), 1))], axis=1)  # (K, 4)
    coef = np.einsum("ik,mkj->mij", np.linalg.pinv(design), pts)  # (M, 4, 2): affine camera
    residual = pts - np.einsum("ki,mij->mkj", design, coef)
    scale = np.maximum(np.sqrt((coef[:, :3] ** 2).sum(axis=(1, 2)) / 2.0), 1e-9)  # px per cm
    pose = coef[:, 2] / scale[:, None]  # the depth axis seen in the image: ~ (yaw, pitch)
    return (residual / scale[:, None, None]).reshape(len(pts), -1), pose


def step_scores(desc: np.ndarray, pose: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """(score, step in cm) at every position of ``desc`` (M, D) with ``pose`` (M, 2) (module doc), each
    (M,) float64; 0 where either side has fewer than ``window`` rows. All positions at once: (M', 2w, ...)
    sliding windows and a batched solve of the normal equations."""
    m = len(desc)
    score, dist = np.zeros(m), np.zeros(m)
    if m < 2 * window:
        return score, dist
    w2 = 2 * window
    d = np.lib.stride_tricks.sliding_window_view(np.asarray(desc, np.float64), w2, axis=0)  # (M', D, 2w)
    d = np.moveaxis(d, 2, 1)  # (M', 2w, D): rows t - window .. t + window - 1
    p = np.moveaxis(np.lib.stride_tricks.sliding_window_view(np.asarray(pose, np.float64), w2, axis=0), 2, 1)
    side = np.broadcast_to((np.arange(w2) >= window).astype(np.float64), p.shape[:2])
    x = np.concatenate([np.ones(p.shape[:2] + (1,)), p - p.mean(axis=1, keepdims=True), side[..., None]],
                       axis=2)  # (M', 2w, 4)  # fmt: skip
    xtx = np.einsum("tki,tkj->tij", x, x) + 1e-12 * np.eye(x.shape[2])
    b = np.linalg.solve(xtx, np.einsum("tki,tkd->tid", x, d))  # (M', 4, D)
    spread = np.median(np.abs(d - np.einsum("tki,tid->tkd", x, b)).reshape(len(d), -1), axis=1)
    step = np.sqrt(np.mean(b[:, -1] ** 2, axis=1))
    dist[window : m - window + 1] = step
    score[window : m - window + 1] = step / np.maximum(spread, 1e-9)
    return score, dist


def find_identity_switches(landmarks_px: np.ndarray, face_found: np.ndarray,
                           config: IdentitySwitchConfig | None = None) -> list[IdentitySwitch]:
    """Identity switches within one shot. landmarks_px: (N, 478, 2); face_found: (N,) bool. Each switch's
    frame indexes these N frames: the first frame with a face of the new person."""
    config = config or IdentitySwitchConfig()
    lm = np.asarray(landmarks_px, np.float64)
    found = np.asarray(face_found, bool) & np.isfinite(lm).all(axis=(1, 2))
    rows = np.flatnonzero(found)
    if not config.enabled or len(rows) < 2 * config.window:
        return []
    score, dist = step_scores(*geometry_descriptor(lm[rows]), config.window)
    ok = (score >= config.min_score) & (dist >= config.min_distance)
    out: list[IdentitySwitch] = []
    for t in np.flatnonzero(ok):
        lo, hi = max(0, t - config.window), t + config.window + 1
        if score[t] >= score[lo:hi].max() and (not out or rows[t] - out[-1].frame > config.window):
            out.append(IdentitySwitch(int(rows[t]), round(float(score[t]), 3), round(float(dist[t]), 5)))
    return out

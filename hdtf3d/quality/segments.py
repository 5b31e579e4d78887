"""A clip's segments: where the picture cuts (:mod:`.shots`) or another person takes over
(:mod:`.identity_switch`), as one sorted list of cuts with their source and score.

Neither the smoother nor the clip shape may span a cut: the tracking pipeline fits and publishes every
segment as a clip of its own (``pipelines.track_shots``; docs/in-the-wild.md). Identity switches are
looked for inside each image shot only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hdtf3d.quality.identity_switch import IdentitySwitchConfig, find_identity_switches
from hdtf3d.quality.shots import ShotConfig, face_jumps, find_cuts

SOURCES = ("image", "face", "identity")  #: what found a cut


@dataclass(frozen=True)
class SegmentConfig:
    """Shot cuts and identity switches (both hashed into every shard through ``TrackConfig``)."""

    enabled: bool = True  #: split at all (False: one segment, as before schema 2.1)
    #: reset the face tracker at a likely cut (:class:`hdtf3d.quality.shots.CutWatch`), so the new shot's
    #: face is detected rather than tracked on from the old shot's landmarks
    redetect: bool = True
    shots: ShotConfig = field(default_factory=ShotConfig)
    identity: IdentitySwitchConfig = field(default_factory=IdentitySwitchConfig)


@dataclass(frozen=True)
class Cut:
    """The first frame of a new segment and what found it."""

    frame: int  #: index of the first frame after the cut
    source: str  #: "image" (image change), "face" (the face jumped) or "identity" (another person)
    score: float  #: image: change 0-1; face: jump in face widths; identity: step score

    def to_json(self) -> dict[str, Any]:
        return {"frame": self.frame, "source": self.source, "score": self.score}


@dataclass(frozen=True)
class Segments:
    """The segments of a clip of ``num_frames`` frames, split at ``cuts`` (sorted by frame)."""

    num_frames: int
    cuts: tuple[Cut, ...]

    def bounds(self) -> list[tuple[int, int]]:
        """(start, stop) frame ranges of the segments, in order."""
        edges = [0, *(c.frame for c in self.cuts), self.num_frames]
        return list(zip(edges[:-1], edges[1:], strict=True))

    def shot_index(self) -> np.ndarray:
        """(N,) int32: 0 in the first segment, +1 after every cut."""
        index = np.zeros(self.num_frames, np.int32)
        for c in self.cuts:
            index[c.frame :] += 1
        return index


def segment_clip(signatures: np.ndarray, landmarks_px: np.ndarray, face_found: np.ndarray,
                 config: SegmentConfig | None = None) -> Segments:
    """Cuts of a clip. signatures: (N, shots.SIGNATURE_SIZE); landmarks_px: (N, 478, 2); face_found: (N,)."""
    config = config or SegmentConfig()
    if not config.enabled:
        return Segments(len(face_found), ())
    shots = find_cuts(signatures, landmarks_px, face_found, config.shots)
    jump = face_jumps(landmarks_px, face_found)
    cuts = []
    for i in shots.cuts:
        by_image = float(shots.change[i]) >= config.shots.min_change
        score = float(shots.change[i]) if by_image else float(jump[i])
        cuts.append(Cut(int(i), "image" if by_image else "face", round(score, 4)))
    for start, stop in shots.bounds():
        part = slice(start, stop)
        for switch in find_identity_switches(landmarks_px[part], face_found[part], config.identity):
            cuts.append(Cut(start + switch.frame, "identity", switch.score))
    cuts.sort(key=lambda c: c.frame)
    return Segments(len(shots.shot_index), tuple(cuts))

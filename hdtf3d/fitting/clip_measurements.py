"""Typed per-clip measurements: the frame stages' outputs stacked over a whole clip.

The whole-clip stage (:mod:`hdtf3d.fitting.clip_stage`) needs the whole sequence (the camera fit's
shared focal length, the RTS smoother) but only parameters, never pixels: ~20 KB per frame.
:class:`MeasurementsBuilder` appends batch by batch; :meth:`MeasurementsBuilder.finish` stacks them.
Field names are the shard's column names wherever a measurement is stored as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from hdtf3d.encoders.code_layout import COARSE_SPLITS, N_EXPRESSION
from hdtf3d.types import EncoderCrops, FaceTrack, FlameCodes, FrameBatch

#: widths of the encoder outputs (EMOCA-v2 / FLAME sizes), for the NaN codes of landmarks-only runs
CODE_WIDTHS = dict(COARSE_SPLITS) | {"expression_coarse": N_EXPRESSION}
#: FlameCodes fields, in their order
CODE_FIELDS = tuple(f.name for f in fields(FlameCodes))


@dataclass(frozen=True)
class ClipMeasurements:
    """Per-frame perception and encoder outputs of one clip of N frames.

    timestamp_s: (N,) float64 presentation times from the clip start.
    face_found: (N,) bool primary face tracked.
    num_faces: (N,) int16 faces the detector saw (-1: tracked frame, detector not run).
    det_box_xyxy: (N, 4) float32 box, pixels; det_score: (N,) float32 (NaN where not found).
    landmarks_px: (N, 478, 2) float32 full-frame pixels (NaN where not found).
    landmark_confidence: (N,) float32 face-presence score of the mesh model.
    presence_logit: (N,) float32 its logit (NaN where not found or not measured).
    implausible_reason: (N,) object str why a face was rejected as not human (face_found False) or kept
        as doubtful (True), '' if neither (:mod:`hdtf3d.perception.plausibility`).
    crop_affine: (N, 2, 3) float64 full frame -> encoder crop (NaN when the encoders did not run).
    codes: the encoder outputs, :class:`hdtf3d.types.FlameCodes` with B = N, float32 (NaN when the
        encoders did not run).
    """

    timestamp_s: np.ndarray
    face_found: np.ndarray
    num_faces: np.ndarray
    det_box_xyxy: np.ndarray
    det_score: np.ndarray
    landmarks_px: np.ndarray
    landmark_confidence: np.ndarray
    presence_logit: np.ndarray
    implausible_reason: np.ndarray
    crop_affine: np.ndarray
    codes: FlameCodes

    @property
    def num_frames(self) -> int:
        return int(self.face_found.shape[0])


#: ClipMeasurements fields that are shard columns as they are (the rest: crop_affine, codes)
MEASURED_COLUMNS = (
    "timestamp_s", "face_found", "num_faces", "det_box_xyxy", "det_score", "landmarks_px",
    "landmark_confidence", "presence_logit", "implausible_reason",
)  # fmt: skip
#: encoder outputs stored as they are (column = FlameCodes field)
STORED_CODES = ("shape", "pose_global", "albedo", "light_sh", "cam_weak")


@dataclass
class MeasurementsBuilder:
    """Appends the frame stages' outputs batch by batch; ``finish`` stacks them."""

    parts: dict[str, list[np.ndarray]] = field(default_factory=dict)
    num_frames: int = 0

    def _add(self, name: str, value: np.ndarray) -> None:
        self.parts.setdefault(name, []).append(np.asarray(value))

    def append(
        self, batch: FrameBatch, track: FaceTrack, crops: EncoderCrops | None, codes: FlameCodes | None
    ) -> None:
        """Add one batch; ``crops``/``codes`` None (encoders off) store NaN crop affines and codes."""
        b = len(batch)
        self._add("timestamp_s", batch.timestamps_s.astype(np.float64))
        self._add("face_found", track.found.astype(bool))
        self._add("num_faces", track.num_faces.astype(np.int16))
        self._add("det_box_xyxy", track.boxes_xyxy.astype(np.float32))
        self._add("det_score", track.det_scores.astype(np.float32))
        self._add("landmarks_px", track.landmarks.astype(np.float32))
        self._add("landmark_confidence", track.confidence.astype(np.float32))
        logit = track.presence_logit if track.presence_logit is not None else np.full(b, np.nan)
        self._add("presence_logit", np.asarray(logit, np.float32))
        reason = track.implausible_reason if track.implausible_reason is not None else np.full(b, "", object)
        self._add("implausible_reason", np.asarray(reason, object))
        affine = crops.affine.astype(np.float64) if crops is not None else np.full((b, 2, 3), np.nan)
        self._add("crop_affine", affine)
        for name in CODE_FIELDS:
            if codes is None:
                self._add(name, np.full((b, CODE_WIDTHS[name]), np.nan, np.float32))
            else:
                self._add(name, np.asarray(getattr(codes, name), dtype=np.float32))
        self.num_frames += b

    def finish(self) -> ClipMeasurements:
        """Concatenate into whole-clip arrays, shapes (N, ...); the builder is emptied."""
        arrays = {k: np.concatenate(v, axis=0) for k, v in self.parts.items()}
        self.parts = {}
        codes = FlameCodes(**{name: arrays.pop(name) for name in CODE_FIELDS})
        return ClipMeasurements(codes=codes, **arrays)

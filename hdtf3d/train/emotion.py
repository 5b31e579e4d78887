"""Emotion templates and emotion manipulation (paper §3.5).

A template is the mean expression psi over the frames an external emotion classifier labelled with that
emotion. As in the paper the default source is E_c's psi (the shards' ``expression_coarse`` column);
``source="expression"`` averages the stored training target instead (E_e's psi, or the landmark-fitted
psi when the tracker fitted expressions). The paper's frame selection (an emotion network run on every
MEAD frame, keeping the frames it labels with the video's emotion) is not available here: the caller
supplies the per-frame labels as a CSV from any classifier. Manipulation adds
``w * template`` to the predicted psi with the paper's mouth dimensions (its 1st and 4th expression
components, 0-based indices 0 and 3) masked out, w in [0, 1] (eq. 16).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hdtf3d.array_files import read_npz
from hdtf3d.errors import HDTF3DError, ShardError
from hdtf3d.shards.reader import read_shard
from hdtf3d.train.dataset import manifest_clips

MOUTH_DIMS = (0, 3)  #: 0-based psi components tied to mouth opening (paper: "1st and 4th dimension")
LABEL_COLUMNS = ("clip_id", "frame_index", "emotion")
SOURCES = ("expression_coarse", "expression")  #: columns a template may average (default first)


@dataclass(frozen=True)
class EmotionTemplates:
    """names: emotion names (E,); templates: (E, 50) float32 mean psi; counts: (E,) frames averaged;
    source: the shard column averaged (``expression_coarse`` or ``expression``)."""

    names: list[str]
    templates: np.ndarray
    counts: np.ndarray
    source: str = SOURCES[0]

    def template(self, name: str, where: Path | None = None) -> np.ndarray:
        """The (50,) template of ``name`` (HDTF3DError listing the known names otherwise)."""
        if name not in self.names:
            raise HDTF3DError(where, f"no template for emotion '{name}' (have: {', '.join(self.names)})")
        return self.templates[self.names.index(name)]


def emotion_weights(weight: float, size: int = 50) -> np.ndarray:
    """The weighting vector w of eq. 16: (size,) float32, ``weight`` everywhere except 0 at MOUTH_DIMS."""
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"emotion weight {weight} outside [0, 1]")
    w = np.full(size, weight, dtype=np.float32)
    w[list(MOUTH_DIMS)] = 0.0
    return w


def apply_emotion(expression: np.ndarray, template: np.ndarray, weight: float) -> np.ndarray:
    """expression (N, 50) + w * template (50,) with the mouth dimensions untouched -> (N, 50)."""
    w = emotion_weights(weight, expression.shape[-1])
    return (expression + w * template.astype(expression.dtype)).astype(expression.dtype)


def read_labels(path: Path) -> dict[str, list[tuple[int, str]]]:
    """labels.csv (header clip_id,frame_index,emotion) -> {clip_id: [(frame_index, emotion), ...]}."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
            header = tuple(rows[0].keys()) if rows else ()
    except OSError as exc:
        raise HDTF3DError(path, f"cannot read labels: {exc.strerror or exc}") from exc
    if not rows or not set(LABEL_COLUMNS) <= set(header):
        raise HDTF3DError(path, f"labels need a header {','.join(LABEL_COLUMNS)} and at least one row")
    out: dict[str, list[tuple[int, str]]] = {}
    for line, row in enumerate(rows, start=2):
        try:
            frame = int(row["frame_index"])
        except (TypeError, ValueError) as exc:
            bad = row["frame_index"]
            raise HDTF3DError(path, f"line {line}: frame_index {bad!r} is not an integer") from exc
        emotion = (row["emotion"] or "").strip()
        if not emotion:
            raise HDTF3DError(path, f"line {line}: empty emotion")
        out.setdefault(row["clip_id"], []).append((frame, emotion))
    return out


def build_templates(shard_dir: Path, labels_path: Path, source: str = SOURCES[0]) -> EmotionTemplates:
    """Average psi (column ``source``) per emotion over labelled frames with a measured face.

    A labelled frame counts when ``face_found`` and its psi is finite; a labelled clip whose ``source``
    column is null everywhere (e.g. tracked without E_c) is an error, never silently skipped.
    """
    if source not in SOURCES:
        raise ValueError(f"source {source!r} not one of {SOURCES}")
    labels = read_labels(labels_path)
    shards = {clip_id: shard for clip_id, shard, *_ in manifest_clips(shard_dir, need_audio=False)[0]}
    unknown = sorted(set(labels) - set(shards))
    if unknown:
        raise HDTF3DError(labels_path, f"clips not in the shard directory's manifest: {unknown[:5]}")
    sums: dict[str, np.ndarray] = {}
    counts: dict[str, int] = {}
    for clip_id in sorted(labels):
        s = read_shard(shards[clip_id])
        psi, found = s.array(source).astype(np.float64), s.array("face_found")
        if not np.isfinite(psi).all(1).any():
            other = SOURCES[1 - SOURCES.index(source)]
            raise ShardError(shards[clip_id], f"column {source} holds no value (not stored when tracked): "
                                              f"use --source {other}")
        for frame, emotion in labels[clip_id]:
            if not 0 <= frame < s.num_frames:
                last = s.num_frames - 1
                raise HDTF3DError(labels_path, f"{clip_id}: frame_index {frame} outside 0..{last}")
            if found[frame] and np.isfinite(psi[frame]).all():
                sums[emotion] = sums.get(emotion, 0.0) + psi[frame]
                counts[emotion] = counts.get(emotion, 0) + 1
    if not counts:
        raise ShardError(shard_dir, "no labelled frame has a measured face")
    names = sorted(counts)
    templates = np.stack([sums[n] / counts[n] for n in names]).astype(np.float32)
    return EmotionTemplates(names, templates, np.array([counts[n] for n in names], np.int64), source)


def save_templates(templates: EmotionTemplates) -> bytes:
    """The .npz bytes: ``names`` (E,) str, ``templates`` (E, 50) float32, ``counts`` (E,) int64 and
    ``source`` (the column averaged)."""
    buf = io.BytesIO()
    np.savez(buf, names=np.array(templates.names), templates=templates.templates, counts=templates.counts,
             source=np.array(templates.source))
    return buf.getvalue()


def load_templates(path: Path) -> EmotionTemplates:
    """Read a templates .npz written by ``hdtf3d emotion-template``."""
    z = read_npz(path, error=HDTF3DError)  # declared sizes checked against the file and a limit first
    try:
        source = str(z["source"]) if "source" in z else "expression"  # older files: E_e's psi
        return EmotionTemplates([str(n) for n in z["names"]], z["templates"].astype(np.float32),
                                z["counts"].astype(np.int64), source)
    except (KeyError, ValueError, TypeError) as exc:
        raise HDTF3DError(path, f"not an emotion-template file: {exc}") from exc

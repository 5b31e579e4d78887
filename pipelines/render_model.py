"""Shaded renders of a shard's posed face model (``hdtf3d render`` without or next to ``--video``).

``ModelFrames`` poses the face model with each row's parameters (identity shape from the metadata,
expression, jaw, neck, eyes) and draws it with the software rasteriser of :mod:`hdtf3d.viz.raster`:
in the shard's own camera (``view="camera"``: the head moves as tracked or as ``animate`` resampled it;
image of the shard's width x height) or in a fixed frontal camera (``view="front"``: the head pose is
left out, the face framed once from the neutral mesh). Rows without finite parameters (or, in the
camera view, without a camera) are drawn as an empty frame tagged "no fit".
"""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np

from hdtf3d.face_model.loaded import FaceAssets
from hdtf3d.fitting.projection import camera_points
from hdtf3d.shards.reader import Shard
from hdtf3d.viz.geometry import FrameParams, finite_frames, posed_vertices
from hdtf3d.viz.raster import BACKGROUND, front_camera, shade_mesh

VIEWS = ("camera", "front")
FRONT_SIZE = (512, 512)  #: (width, height) of the front view


class ModelFrames:
    """Shaded model images of a shard's rows, computed in chunks."""

    def __init__(self, shard: Shard, face: FaceAssets, params: FrameParams, view: str = "camera",
                 chunk: int = 32) -> None:
        if view not in VIEWS:
            raise ValueError(f"view {view!r} not one of {VIEWS}")
        self.shard, self.face, self.params, self.view, self.chunk = shard, face, params, view, chunk
        self.model = face.model(len(params.shape), params.expression.shape[1])
        self.faces = np.asarray(face.data.faces, np.int64)
        self.ok = finite_frames(params) if view == "camera" else (
            np.isfinite(params.expression).all(1) & np.isfinite(params.pose_jaw).all(1))
        md = shard.metadata
        self.size = (int(md["width"]), int(md["height"])) if view == "camera" else FRONT_SIZE
        self._front: tuple[np.ndarray, np.ndarray, float, np.ndarray] | None = None
        if view == "front":
            z, e0 = np.zeros((1, 3)), np.zeros((1, params.expression.shape[1]))
            neutral = self.model.forward(shape=params.shape[None], expression=e0, pose_jaw=z, pose_neck=z,
                                         pose_eye_left=z, pose_eye_right=z).vertices
            self._front = front_camera(neutral, self.size)
        self.two_sided = False  # FLAME and the demo mesh wind counter-clockwise: back faces are culled

    def _camera(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-frame rotation (n, 3), translation (n, 3), focal (n,), principal point (n, 2)."""
        if self._front is not None:
            r, t, f, pp = self._front
            n = len(idx)
            return np.tile(r, (n, 1)), np.tile(t, (n, 1)), np.full(n, f), np.tile(pp, (n, 1))
        p = self.params
        return p.cam_rotation[idx], p.cam_translation[idx], p.focal_px[idx], p.principal_point_px[idx]

    def render(self, frames: np.ndarray, labels: list[str]) -> list[np.ndarray]:
        """Images (H, W, 3) uint8 RGB of rows ``frames`` (int array), each tagged with its label."""
        w, h = self.size
        out = []
        good = frames[self.ok[frames]]
        images: dict[int, np.ndarray] = {}
        if good.size:
            verts = posed_vertices(self.model, self.params, good)
            rot, tr, f, pp = self._camera(good)
            cam = camera_points(verts, rot, tr)
            px = f[:, None, None] * cam[..., :2] / cam[..., 2:3] + pp[:, None, :]
            blank = np.full((h, w, 3), BACKGROUND, np.uint8)
            for k, row in enumerate(good):
                images[int(row)] = shade_mesh(blank, cam[k], px[k], self.faces, two_sided=self.two_sided)
        for row, label in zip(frames, labels, strict=True):
            img = images.get(int(row))
            if img is None:
                img = np.full((h, w, 3), BACKGROUND, np.uint8)
                cv2.putText(img, "no fit", (10, 40), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 60, 60), 2,
                            cv2.LINE_AA)
            cv2.putText(img, label, (10, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
            out.append(img)
        return out

    def iter_all(self, keep: np.ndarray, label: str) -> Iterator[tuple[int, np.ndarray]]:
        """(row, image) for the rows ``keep`` selects (bool (N,)), in order."""
        rows = np.flatnonzero(keep)
        for b in range(0, len(rows), self.chunk):
            sub = rows[b:b + self.chunk]
            yield from zip((int(r) for r in sub), self.render(sub, [f"{label} #{r}" for r in sub]),
                           strict=True)

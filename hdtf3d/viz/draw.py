"""Pure drawing functions for overlays (OpenCV). Images are (H, W, 3) uint8 RGB, modified copies returned."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: RGB colours
DETECTED = (0, 255, 0)  #: MediaPipe landmarks as detected
PROJECTED = (255, 0, 255)  #: the fitted face model's landmarks projected with the optimised camera
WIRE = (80, 160, 255)  #: fitted mesh wireframe
FLAG_INTERPOLATED = (255, 200, 0)
FLAG_LOW_CONFIDENCE = (255, 60, 60)


@dataclass(frozen=True)
class OverlayStyle:
    """Drawing options."""

    point_radius: int = 1  #: landmark dot radius, pixels
    wire_thickness: int = 1  #: wireframe line width, pixels
    draw_wireframe: bool = True  #: draw the fitted mesh edges


DEFAULT_STYLE = OverlayStyle()


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) of a triangle list faces (F, 3)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0)
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)


def _finite_rows(points: np.ndarray) -> np.ndarray:
    return np.isfinite(points).all(axis=-1)


def draw_points(image: np.ndarray, points: np.ndarray, color: tuple[int, int, int], radius: int) -> None:
    """Draw dots at points (K, 2) pixels (non-finite skipped), in place."""
    for x, y in points[_finite_rows(points)]:
        cv2.circle(image, (int(round(x)), int(round(y))), radius, color, -1, lineType=cv2.LINE_AA)


def draw_wireframe(image: np.ndarray, vertices_px: np.ndarray, edges: np.ndarray, thickness: int) -> None:
    """Draw mesh edges (E, 2) between projected vertices (V, 2) pixels, in place."""
    ok = _finite_rows(vertices_px)
    keep = ok[edges[:, 0]] & ok[edges[:, 1]]
    segs = np.round(vertices_px[edges[keep]]).astype(np.int32)  # (E', 2, 2)
    cv2.polylines(image, list(segs), False, WIRE, thickness, lineType=cv2.LINE_AA)


def draw_overlay(
    image: np.ndarray,
    detected: np.ndarray | None,
    projected: np.ndarray | None,
    vertices_px: np.ndarray | None,
    edges: np.ndarray | None,
    label: str,
    interpolated: bool,
    low_confidence: bool,
    style: OverlayStyle | None = None,
) -> np.ndarray:
    """One overlay frame.

    image (H, W, 3) uint8; detected (478, 2) and projected (K, 2) pixels; vertices_px (V, 2) with
    edges (E, 2) for the wireframe; flagged frames get a coloured border and a text tag.
    """
    style = style or DEFAULT_STYLE
    out = np.ascontiguousarray(image.copy())
    if style.draw_wireframe and vertices_px is not None and edges is not None:
        draw_wireframe(out, vertices_px, edges, style.wire_thickness)
    if detected is not None:
        draw_points(out, detected, DETECTED, style.point_radius)
    if projected is not None:
        draw_points(out, projected, PROJECTED, style.point_radius)
    tags = []
    if interpolated:
        tags.append(("INTERPOLATED", FLAG_INTERPOLATED))
    if low_confidence:
        tags.append(("LOW CONFIDENCE", FLAG_LOW_CONFIDENCE))
    h, w = out.shape[:2]
    for k, (text, color) in enumerate(tags):
        cv2.rectangle(out, (k * 3, k * 3), (w - 1 - k * 3, h - 1 - k * 3), color, 3)
        cv2.putText(out, text, (10, 40 + 22 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.6, color, 2, cv2.LINE_AA)
    cv2.putText(out, label, (10, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def contact_sheet(frames: list[np.ndarray], columns: int = 4, tile_width: int = 320) -> np.ndarray:
    """Tile frames (each (H, W, 3) uint8) into one (rows*h, columns*tile_width, 3) image."""
    if not frames:
        raise ValueError("contact_sheet needs at least one frame")
    h0, w0 = frames[0].shape[:2]
    th = max(1, round(h0 * tile_width / w0))
    tiles = [cv2.resize(f, (tile_width, th), interpolation=cv2.INTER_AREA) for f in frames]
    rows = -(-len(tiles) // columns)
    sheet = np.zeros((rows * th, columns * tile_width, 3), np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, columns)
        sheet[r * th : (r + 1) * th, c * tile_width : (c + 1) * tile_width] = t
    return sheet

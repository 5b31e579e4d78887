"""A small software rasteriser for the posed face model (numpy + OpenCV, no GPU, no extra dependency).

Triangles are drawn far to near (painter's algorithm) with ``cv2.fillConvexPoly``, back faces culled,
flat Lambert shading with a light at the camera: ``colour = base * (ambient + (1 - ambient) * cos)``,
where cos is the angle between the triangle's normal and the direction to the camera. Good enough to
watch lip motion; not a photometric renderer (no albedo texture, no SH lighting).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

SKIN = (205, 170, 150)  #: RGB base colour of the shaded face
BACKGROUND = (28, 28, 32)  #: RGB background of a model-only frame


@dataclass(frozen=True)
class ShadeStyle:
    """Rasteriser options."""

    base: tuple[int, int, int] = SKIN  #: RGB base colour
    ambient: float = 0.25  #: light that reaches every face, in [0, 1]
    subpixel_bits: int = 2  #: fixed-point bits of cv2.fillConvexPoly (smoother edges)


DEFAULT_SHADE = ShadeStyle()


def triangle_shading(cam_vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-space vertices (V, 3) (OpenCV frame: z forward), faces (F, 3) ->
    (cos (F,) of the angle between each normal and the direction to the camera, depth (F,) of the
    centroid). cos <= 0 means the triangle faces away (culled)."""
    tri = cam_vertices[faces]  # (F, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(1)
    to_cam = -centre / np.linalg.norm(centre, axis=1, keepdims=True).clip(1e-12)
    n = normal / np.linalg.norm(normal, axis=1, keepdims=True).clip(1e-12)
    return np.einsum("fk,fk->f", n, to_cam), centre[:, 2]


def shade_mesh(image: np.ndarray, cam_vertices: np.ndarray, pixels: np.ndarray, faces: np.ndarray,
               style: ShadeStyle = DEFAULT_SHADE, two_sided: bool = False) -> np.ndarray:
    """Draw a mesh into a copy of ``image`` (H, W, 3) uint8.

    cam_vertices (V, 3) camera-space positions (for depth order and shading), pixels (V, 2) their
    projections, faces (F, 3). Triangles with a non-finite corner or behind the camera are skipped;
    with ``two_sided`` back faces are shaded by |cos| instead of culled (for meshes of unknown winding).
    """
    out = np.ascontiguousarray(image.copy())
    cos, depth = triangle_shading(cam_vertices, faces)
    ok = np.isfinite(pixels).all(1)[faces].all(1) & (cam_vertices[faces][..., 2] > 0).all(1)
    ok &= np.isfinite(cos)
    if two_sided:
        cos = np.abs(cos)
    ok &= cos > 0
    idx = np.flatnonzero(ok)
    idx = idx[np.argsort(-depth[idx], kind="stable")]  # far first
    scale = 1 << style.subpixel_bits
    pts = np.round(pixels[faces[idx]] * scale).astype(np.int32)  # (F', 3, 2)
    light = style.ambient + (1.0 - style.ambient) * np.clip(cos[idx], 0.0, 1.0)
    colours = np.clip(np.asarray(style.base, np.float64)[None] * light[:, None], 0, 255).astype(np.int32)
    for tri, colour in zip(pts, colours, strict=True):
        cv2.fillConvexPoly(out, tri, tuple(int(c) for c in colour), lineType=cv2.LINE_AA,
                           shift=style.subpixel_bits)
    return out


def front_camera(vertices: np.ndarray, size: tuple[int, int], fill: float = 0.8,
                 focal_px: float | None = None) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """A fixed frontal camera framing model-space vertices (N, V, 3) (all frames) in an image of
    ``size`` = (width, height): the face's height fills ``fill`` of the image.

    Returns (rotation (3,) zero, translation (3,) metres, focal_px, principal_point (2,)) in the schema
    convention (X_cam = diag(1, -1, -1) R X + t).
    """
    w, h = size
    finite = vertices[np.isfinite(vertices).all(-1)]
    lo, hi = finite.min(0), finite.max(0)
    centre = (lo + hi) / 2.0
    f = float(focal_px or max(w, h) * 1.5)
    extent = max(float(hi[1] - lo[1]), float(hi[0] - lo[0]) * h / w, 1e-6)
    depth = f * extent / (fill * h)
    # X_cam = F X + t: put the centre on the optical axis at that depth (F flips y and z)
    translation = np.array([-centre[0], centre[1], depth + centre[2]])
    return np.zeros(3), translation, f, np.array([w / 2.0, h / 2.0])

"""Display orientation of stored video frames (rotation/mirror metadata, e.g. portrait phone video).

FFmpeg stores it as a 3×3 display matrix; we map right-angle matrices to a transpose + row/column flips
and apply them the way ``ffmpeg`` auto-rotates.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import av
import cv2
import numpy as np
from av.sidedata.sidedata import Type as SideDataType

from hdtf3d.errors import MediaError


@dataclass(frozen=True)
class Orientation:
    """Right-angle display transform of stored frames: transpose first, then flip rows/columns."""

    transpose: bool = False
    flip_rows: bool = False
    flip_cols: bool = False

    @property
    def rotation_deg(self) -> int:
        """Counter-clockwise rotation in degrees, ignoring any mirror component (0, 90, 180, 270)."""
        if self.transpose:
            return 90 if self.flip_rows else 270
        return 180 if self.flip_rows and self.flip_cols else 0


def orientation_from_display_matrix(matrix: np.ndarray | None) -> Orientation | None:
    """Display transform from an FFmpeg display matrix.

    matrix: (9,) int32 16.16 fixed point ``[a b u c d v x y w]`` (None = no metadata). A stored pixel at
    column ``p``, row ``q`` is shown at ``(a·p + c·q, b·p + d·q)`` (+ offset), which is the convention
    ``ffmpeg`` uses to auto-rotate. Returns None for a non-right-angle rotation.
    """
    if matrix is None:
        return Orientation()
    a, b, c, d = (float(matrix[i]) / 65536.0 for i in (0, 1, 3, 4))
    sa, sb, sc, sd = (int(round(x)) for x in (a, b, c, d))
    if max(abs(a - sa), abs(b - sb), abs(c - sc), abs(d - sd)) > 1e-3:
        return None
    if sa == 0 and sd == 0 and abs(sb) == 1 and abs(sc) == 1:  # axes swapped: out[b·p, c·q] = src[q, p]
        return Orientation(transpose=True, flip_rows=sb < 0, flip_cols=sc < 0)
    if sb == 0 and sc == 0 and abs(sa) == 1 and abs(sd) == 1:  # out[d·q, a·p] = src[q, p]
        return Orientation(transpose=False, flip_rows=sd < 0, flip_cols=sa < 0)
    return None


def orient_images(images: np.ndarray, orientation: Orientation) -> np.ndarray:
    """Apply a display transform to a batch.

    images: (B, H, W, C) -> (B, H', W', C) C-contiguous ((W, H) swapped when ``orientation.transpose``).
    """
    out = images
    if orientation.transpose:
        out = out.transpose(0, 2, 1, 3)
    if orientation.flip_rows:
        out = out[:, ::-1]
    if orientation.flip_cols:
        out = out[:, :, ::-1]
    return np.ascontiguousarray(out) if out is not images else images


def orient_into(image: np.ndarray, orientation: Orientation, out: np.ndarray) -> None:
    """Write one oriented image into ``out`` (OpenCV: cache-friendly, ~10x numpy's strided transpose).

    image: (H, W, 3) uint8 (rows may be padded); out: (H', W', 3) uint8 C-contiguous, the displayed size.
    Same result as :func:`orient_images`.
    """
    o = orientation
    if not o.transpose:
        if o.flip_rows or o.flip_cols:
            cv2.flip(image, -1 if o.flip_rows and o.flip_cols else (0 if o.flip_rows else 1), dst=out)
        else:
            out[...] = image
    elif o.flip_rows != o.flip_cols:
        code = cv2.ROTATE_90_COUNTERCLOCKWISE if o.flip_rows else cv2.ROTATE_90_CLOCKWISE
        cv2.rotate(image, code, dst=out)
    else:
        cv2.transpose(image, dst=out)
        if o.flip_rows:  # and flip_cols: a transpose followed by a half turn
            cv2.flip(out, -1, dst=out)


#: Decoders whose frames carry side data with its own metadata dictionary: FFmpeg's PNG decoders name the
#: ICC profile of an ``iCCP`` chunk there. PyAV 18.1 wraps that dictionary in an *owning* ``av.Dictionary``
#: when ``frame.side_data`` is read (``SideData.__cinit__`` -> ``wrap_dictionary``), so the wrapper's
#: ``__dealloc__`` frees it and freeing the frame frees it again: a double ``av_dict_free`` and SIGSEGV
#: (e.g. a PNG still named ``.mp4``). For these decoders ``frame.side_data`` is never touched.
NAMED_SIDE_DATA_DECODERS = frozenset({"png", "apng"})

_BY_ROTATION = {
    0: Orientation(),
    90: Orientation(transpose=True, flip_rows=True),
    180: Orientation(flip_rows=True, flip_cols=True),
    270: Orientation(transpose=True, flip_cols=True),
}


def frame_orientation(frame: av.VideoFrame, path: Path, decoder: str) -> Orientation:
    """Display transform of a decoded frame from its display-matrix side data (none = identity).

    ``decoder`` is the codec context's name. For :data:`NAMED_SIDE_DATA_DECODERS` the rotation comes from
    ``frame.rotation`` (PyAV reads the matrix in C, wrapping nothing) and mirroring is not detected; image
    formats have no display matrix of their own anyway.
    """
    if decoder in NAMED_SIDE_DATA_DECODERS:
        orientation = _BY_ROTATION.get(int(frame.rotation) % 360)
    else:
        side = frame.side_data.get(SideDataType.DISPLAYMATRIX) if frame.side_data else None
        matrix = np.frombuffer(bytes(side), dtype="<i4")[:9] if side is not None else None
        orientation = orientation_from_display_matrix(matrix)
    if orientation is None:
        raise MediaError(path, f"unsupported display rotation {frame.rotation} deg (not a right angle)")
    return orientation

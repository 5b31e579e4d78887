"""Bounded reading of ``.npz`` / ``.npy`` files from elsewhere (FLAME models, embeddings, templates).

``np.load`` trusts the file: it allocates whatever shape a member's header declares (a 200-byte member
declaring 60 GiB is an ``_ArrayMemoryError``) and inflates a deflated member to whatever size it
claims. Here every member's ``.npy`` header is read first (a few hundred bytes) and checked before any
array is allocated or any data is inflated:

* only ``.npy`` members, stored or deflated (how ``np.savez`` / ``np.savez_compressed`` write them), no
  object dtypes (pickled data) and no duplicate names;
* the declared shape x itemsize must equal the bytes the zip entry says the member holds, and a
  deflated member may not claim to inflate more than deflate can (:data:`MAX_INFLATE_RATIO`);
* the declared arrays together stay under a limit (:data:`MAX_ARRAY_BYTES` by default; a FLAME 2020
  model is ~55 MB).

Reading then fills an array of exactly the declared size and stops there (zip's CRC is checked at the
end). Every breach raises the caller's error class (default :class:`~hdtf3d.errors.AssetError`, exit 5)
as one line ``<file>: <reason>``.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from hdtf3d.errors import AssetError, HDTF3DError

MAX_ARRAY_BYTES = 1 << 30  #: default limit on the arrays of one file, declared sizes summed (1 GiB)
MAX_INFLATE_RATIO = 1100  #: deflate cannot exceed ~1032:1, so a member claiming more is lying
MAX_CHECKPOINT_BYTES = 8 << 30  #: uncompressed size limit of a PyTorch checkpoint (EMOCA-v2's: ~0.6 GB)
MAX_MEMBERS = 4096  #: members of one archive
_SLACK = 4096  #: bytes of headroom in the inflate-ratio check (tiny members)


@dataclass(frozen=True)
class NpyMember:
    """One ``.npy`` member of an ``.npz``: its key, declared shape/dtype/order and where its data starts."""

    key: str
    shape: tuple[int, ...]
    dtype: np.dtype
    fortran_order: bool
    nbytes: int  #: declared array bytes (shape x itemsize)


def _gib(n: int) -> str:
    return f"{n / (1 << 30):.2f} GiB" if n >= 1 << 26 else f"{n} bytes"


def _read_header(fh: IO[bytes], where: str, error: type[HDTF3DError], path: Path) -> tuple:  # type: ignore[type-arg]
    """(shape, fortran_order, dtype) from a ``.npy`` stream positioned at its start."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            return fmt.read_array_header_1_0(fh)
        if version == (2, 0):
            return fmt.read_array_header_2_0(fh)
    except (ValueError, EOFError, OSError, SyntaxError, zipfile.BadZipFile) as exc:
        raise error(path, f"{where}: not a .npy array ({exc})") from exc
    raise error(path, f"{where}: unsupported .npy format version {version}")


def _check_entry(info: zipfile.ZipInfo, path: Path, error: type[HDTF3DError]) -> None:
    """Stored or deflated, and not claiming to inflate more than deflate can."""
    where = f"member {info.filename!r}"
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise error(path, f"{where}: compression method {info.compress_type} (numpy and torch write "
                          "stored or deflated members); refused")  # fmt: skip
    deflated = info.compress_type == zipfile.ZIP_DEFLATED
    if deflated and info.file_size > MAX_INFLATE_RATIO * info.compress_size + _SLACK:
        raise error(path, f"{where} claims to inflate {info.compress_size} bytes to {_gib(info.file_size)}, "
                          "more than deflate can; refused")  # fmt: skip


def _check_shape(shape: tuple[int, ...], dtype: np.dtype, where: str, path: Path,
                 error: type[HDTF3DError]) -> None:  # fmt: skip
    if any(not isinstance(n, int) or n < 0 for n in shape) or len(shape) > 32:
        raise error(path, f"{where}: invalid shape {shape}")
    if dtype.itemsize == 0 and math.prod(shape) > 0:
        raise error(path, f"{where}: zero-size elements ({dtype}) of shape {shape}")


def _over_limit(total: int, max_bytes: int, what: str) -> str | None:
    if total <= max_bytes:
        return None
    return f"declares {_gib(total)} {what}, more than the limit of {_gib(max_bytes)}; refused"


def _member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path, error: type[HDTF3DError]) -> NpyMember:
    """Check one zip entry's declared sizes (no data is inflated beyond its .npy header)."""
    where = f"member {info.filename!r}"
    if not info.filename.endswith(".npy"):
        raise error(path, f"{where} is not a .npy array")
    _check_entry(info, path, error)
    with zf.open(info) as fh:
        shape, fortran, dtype = _read_header(fh, where, error, path)
        offset = fh.tell()
    if dtype.hasobject:
        raise error(path, f"{where} holds Python objects (pickled data); refused")
    _check_shape(tuple(shape), dtype, where, path, error)
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes != info.file_size - offset:
        raise error(path, f"{where} declares a {shape} {dtype} array ({_gib(nbytes)}) but holds "
                          f"{_gib(max(0, info.file_size - offset))} of data")  # fmt: skip
    return NpyMember(info.filename[: -len(".npy")], tuple(shape), dtype, bool(fortran), nbytes)


def npz_members(path: Path, max_bytes: int = MAX_ARRAY_BYTES, error: type[HDTF3DError] = AssetError
                ) -> list[NpyMember]:  # fmt: skip
    """The checked members of the ``.npz`` at ``path`` (headers only; nothing large is read)."""
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            if len(infos) > MAX_MEMBERS:
                raise error(path, f"{len(infos)} members (at most {MAX_MEMBERS}); refused")
            names = [i.filename for i in infos]
            if len(set(names)) != len(names):
                raise error(path, "duplicate member names; refused")
            members = [_member(zf, info, path, error) for info in infos]
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise error(path, f"not a readable .npz ({type(exc).__name__}: {exc})") from exc
    problem = _over_limit(sum(m.nbytes for m in members), max_bytes, "of arrays")
    if problem:
        raise error(path, problem)
    return members


def _fill(fh: IO[bytes], member: NpyMember, path: Path, error: type[HDTF3DError]) -> np.ndarray:
    """Read exactly the declared bytes into a fresh array, then require the end of the member."""
    count = math.prod(member.shape)
    flat = np.empty(count, dtype=member.dtype)
    view = memoryview(flat.view(np.uint8).reshape(-1).data) if member.nbytes else memoryview(b"")
    done = 0
    while done < member.nbytes:
        n = fh.readinto(view[done:])  # type: ignore[attr-defined]
        if not n:
            raise error(path, f"member '{member.key}.npy' is truncated ({done} of {member.nbytes} bytes)")
        done += n
    if fh.read(1):  # also makes zipfile check the CRC
        raise error(path, f"member '{member.key}.npy' holds more data than its header declares")
    if member.fortran_order:
        return flat.reshape(member.shape[::-1]).transpose()
    return flat.reshape(member.shape)


def read_npz(path: Path | str, max_bytes: int = MAX_ARRAY_BYTES, error: type[HDTF3DError] = AssetError
             ) -> dict[str, np.ndarray]:  # fmt: skip
    """All arrays of the ``.npz`` at ``path``, key -> array, checked as the module docstring says."""
    path = Path(path)
    if not path.is_file():
        raise error(path, "not found (or not a regular file)")
    members = npz_members(path, max_bytes, error)
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for member in members:
                with zf.open(f"{member.key}.npy") as fh:
                    _read_header(fh, member.key, error, path)
                    arrays[member.key] = _fill(fh, member, path, error)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, TypeError) as exc:
        raise error(path, f"corrupt .npz ({type(exc).__name__}: {exc})") from exc
    return arrays


def check_zip_sizes(path: Path, max_bytes: int, error: type[HDTF3DError] = AssetError) -> None:
    """A zip archive's declared uncompressed sizes: summed under ``max_bytes``, each one within what its
    compressed bytes can inflate to (stored or deflated members only). For archives read by other
    libraries (PyTorch checkpoints), before they allocate or inflate anything."""
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise error(path, f"not a readable zip archive ({type(exc).__name__}: {exc})") from exc
    for info in infos:
        _check_entry(info, path, error)
    problem = _over_limit(sum(i.file_size for i in infos), max_bytes, "uncompressed")
    if problem:
        raise error(path, problem)


def read_npy(path: Path | str, max_bytes: int = MAX_ARRAY_BYTES, error: type[HDTF3DError] = AssetError
             ) -> np.ndarray:  # fmt: skip
    """A plain (non-object) ``.npy`` file, its declared size checked against the file and ``max_bytes``."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            shape, fortran, dtype = _read_header(fh, "array", error, path)
            offset = fh.tell()
            if dtype.hasobject:
                raise error(path, "holds Python objects (pickled data); refused")
            _check_shape(tuple(shape), dtype, "array", path, error)
            member = NpyMember("array", tuple(shape), dtype, bool(fortran), math.prod(shape) * dtype.itemsize)
            problem = _over_limit(member.nbytes, max_bytes, "of array")
            if problem:
                raise error(path, problem)
            if member.nbytes != size - offset:
                raise error(path, f"declares a {member.shape} {dtype} array ({_gib(member.nbytes)}) but "
                                  f"holds {_gib(max(0, size - offset))} of data")  # fmt: skip
            return _fill(fh, member, path, error)
    except OSError as exc:
        raise error(path, f"cannot read: {exc.strerror or exc}") from exc
    except (ValueError, TypeError) as exc:
        raise error(path, f"corrupt .npy ({type(exc).__name__}: {exc})") from exc

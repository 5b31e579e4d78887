"""Hostile ``.npz`` / ``.npy`` / pickle arrays are refused before anything large is allocated or inflated.

Every file is made here: members declaring far more than they hold (60 GiB), a real deflate bomb
(2.2 MB that inflates to 2.26 GB), headers claiming more than deflate can produce, other compression
methods, pickles whose few bytes would expand to terabytes. Known answers: ordinary files (the demo
assets, Fortran order, big-endian, 0-d, empty, string arrays) read exactly as ``np.load`` reads them.
"""

from __future__ import annotations

import io
import pickle
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.array_files import MAX_ARRAY_BYTES, read_npy, read_npz
from hdtf3d.cli import main
from hdtf3d.errors import EXIT_ASSET, AssetError
from hdtf3d.face_model.flame import load_face_model
from hdtf3d.face_model.pickle_io import restricted_loads

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "hdtf3d" / "assets" / "demo" / "face_model"
GIB = 1 << 30


def _npy_header(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def _raw_zip(path: Path, name: str, method: int, crc: int, compressed: bytes, size: int) -> Path:
    """A one-member zip written by hand, so its sizes and data can disagree (sizes < 4 GiB)."""
    fname = name.encode()
    local = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, method, 0, 0x21, crc, len(compressed), size,
                        len(fname), 0) + fname  # fmt: skip
    central = struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, method, 0, 0x21, crc,
                          len(compressed), size, len(fname), 0, 0, 0, 0, 0, 0) + fname  # fmt: skip
    offset = len(local) + len(compressed)
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, 1, 1, len(central), offset, 0)
    path.write_bytes(local + compressed + central + end)
    return path


def _deflate_bomb(path: Path, inflated: int) -> Path:
    """A true deflate stream of an .npy header + zeros: ``inflated`` bytes from ~1/1000 of that."""
    chunk = 1 << 20
    header = _npy_header(((inflated - 128) // 8,))
    assert len(header) == 128
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    first = comp.compress(header + bytes(chunk - 128)) + comp.flush(zlib.Z_FULL_FLUSH)
    zeros = comp.compress(bytes(chunk)) + comp.flush(zlib.Z_FULL_FLUSH)  # same bytes for every chunk
    n = inflated // chunk
    crc = zlib.crc32(header + bytes(chunk - 128))
    block = bytes(chunk)
    for _ in range(n - 1):
        crc = zlib.crc32(block, crc)
    stream = first + zeros * (n - 1) + comp.flush(zlib.Z_FINISH)
    return _raw_zip(path, "shapedirs.npy", zipfile.ZIP_DEFLATED, crc, stream, n * chunk)


def _install(model: Path, tmp_path: Path) -> tuple[int, str]:
    emb = DEMO / "demo_mediapipe_embedding.npz"
    args = ["assets", "install-flame", str(model), "--embedding", str(emb), "--to", str(tmp_path / "to")]
    result = CliRunner().invoke(main, args)
    return result.exit_code, result.stderr


def _one_error_line(stderr: str, path: Path, reason: str) -> None:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("hdtf3d: error: ")]
    assert len(errors) == 1 and errors[0].startswith(f"hdtf3d: error: {path}: "), stderr
    assert reason in errors[0], errors[0]
    assert "Traceback" not in stderr and "MemoryError" not in stderr


def test_member_declaring_60_gib_is_refused_without_allocating(tmp_path: Path) -> None:
    data = _npy_header((60 * GIB // 8,)) + bytes(128)
    model = _raw_zip(tmp_path / "model.npz", "shapedirs.npy", zipfile.ZIP_STORED, zlib.crc32(data), data,
                     len(data))  # fmt: skip
    with pytest.raises(Exception) as raw:  # what np.load does with it
        np.load(model)["shapedirs"]
    assert raw.type is not AssetError
    code, err = _install(model, tmp_path)
    assert code == EXIT_ASSET
    _one_error_line(err, model, "60.00 GiB")
    assert not (tmp_path / "to").exists()


def test_deflate_bomb_is_refused_before_inflating(tmp_path: Path) -> None:
    bomb = _deflate_bomb(tmp_path / "bomb.npz", 2260 << 20)  # 2.26 GiB of zeros in about 2.3 MB
    assert bomb.stat().st_size < 2.5e6
    code, err = _install(bomb, tmp_path)
    assert code == EXIT_ASSET
    _one_error_line(err, bomb, "more than the limit")
    probe = ("import resource, sys; from hdtf3d.array_files import read_npz\n"
             "peak = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\nbefore = peak()\n"
             "try: read_npz(sys.argv[1])\nexcept Exception as e: print(type(e).__name__)\n"
             "print(peak() - before)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", probe, str(bomb)], capture_output=True, text=True, cwd=ROOT,
                         timeout=60, check=True).stdout.split()  # fmt: skip
    assert out[0] == "AssetError" and int(out[1]) < 50_000, out  # peak RSS growth in KiB: nothing inflated


def test_header_claiming_more_than_deflate_can_is_refused(tmp_path: Path) -> None:
    data = _npy_header((10**6,)) + bytes(8 * 10**6)
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    stream = comp.compress(data) + comp.flush()
    lie = _raw_zip(tmp_path / "lie.npz", "x.npy", zipfile.ZIP_DEFLATED, 0, stream[:500], len(data))
    with pytest.raises(AssetError, match="more than deflate can"):
        read_npz(lie)


def test_other_compression_methods_and_non_npy_members_are_refused(tmp_path: Path) -> None:
    for method in (zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA):
        path = tmp_path / f"m{method}.npz"
        with zipfile.ZipFile(path, "w", compression=method) as zf:
            zf.writestr("x.npy", _npy_header((1,)) + bytes(8))
        with pytest.raises(AssetError, match="compression method"):
            read_npz(path)
    path = tmp_path / "other.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("x.txt", b"hello")
    with pytest.raises(AssetError, match="not a .npy"):
        read_npz(path)


def test_short_and_long_members_are_refused(tmp_path: Path) -> None:
    header = _npy_header((100,))
    for name, data in (("short", header + bytes(8 * 99)), ("long", header + bytes(808))):
        path = tmp_path / f"{name}.npz"
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("x.npy", data)
        with pytest.raises(AssetError, match="holds"):
            read_npz(path)


def test_npy_declaring_more_than_the_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "big.npy"
    path.write_bytes(_npy_header((60 * GIB // 8,)) + bytes(64))
    with pytest.raises(AssetError, match="60.00 GiB"):
        read_npy(path)
    path.write_bytes(_npy_header((2 * MAX_ARRAY_BYTES // 8,)))
    with pytest.raises(AssetError, match="more than the limit"):
        read_npy(path)


def test_ordinary_files_read_exactly_like_np_load(tmp_path: Path) -> None:
    for demo in sorted(DEMO.glob("*.npz")):
        ours = read_npz(demo)
        with np.load(demo, allow_pickle=False) as ref:
            assert sorted(ours) == sorted(ref.files)
            for key in ref.files:
                assert ours[key].dtype == ref[key].dtype and np.array_equal(ours[key], ref[key])
    rng = np.random.default_rng(3)
    arrays = {"fortran": np.asfortranarray(rng.normal(size=(7, 5, 3))),
              "big_endian": np.arange(9, dtype=">i4"), "zero_d": np.array(2.5), "empty": np.zeros((0, 3)),
              "text": np.array(["ab", "cde"]),
              "bools": rng.random(11) > 0.5}  # fmt: skip
    for compressed in (False, True):
        path = tmp_path / f"mix{compressed}.npz"
        (np.savez_compressed if compressed else np.savez)(path, **arrays)
        ours = read_npz(path)
        for key, value in arrays.items():
            assert ours[key].dtype == value.dtype and ours[key].shape == value.shape
            assert np.array_equal(ours[key], value), key
    np.save(tmp_path / "plain.npy", arrays["fortran"])
    assert np.array_equal(read_npy(tmp_path / "plain.npy"), arrays["fortran"])


def test_pickles_that_would_expand_are_refused(tmp_path: Path) -> None:
    """A few bytes of pickle must not allocate a terabyte: nested list references, sparse shapes, and
    numpy's own reconstruct call with a huge shape."""
    big = [list(range(1000))] * 1000  # one list referenced 1000 times
    keys = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "kintree_table", "weights")
    raw = pickle.dumps(dict.fromkeys(keys, [big] * 10**4), protocol=2)  # 10^10 items in about 10 KB
    assert len(raw) < 100_000
    path = tmp_path / "nested.pkl"
    path.write_bytes(raw)
    with pytest.raises(AssetError, match="v_template"):
        load_face_model(path)
    sparse = (b"\x80\x02cscipy.sparse._csc\ncsc_matrix\nq\x00)\x81q\x01}q\x02(X\x06\x00\x00\x00_shapeq\x03"
              b"J\x00\xe1\xf5\x05J\x00\xe1\xf5\x05\x86q\x04X\x06\x00\x00\x00formatq\x05X\x03\x00\x00\x00cscq"
              b"\x06ub.")  # csc_matrix state with shape (10^8, 10^8)
    holder = restricted_loads(sparse, tmp_path / "s.pkl")
    with pytest.raises(ValueError, match="larger than the limit"):
        holder.to_dense()
    recon = (b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n"
             b"J\x00\xe1\xf5\x05\x85C\x01b\x87R.")  # _reconstruct(ndarray, (10^8,), b"b")
    with pytest.raises(AssetError, match="refused to reconstruct"):
        restricted_loads(recon, tmp_path / "r.pkl")


def test_wheel_member_declaring_too_much_is_refused_unread(tmp_path: Path) -> None:
    from hdtf3d.assets.mediapipe_wheel import MAX_MEMBER_BYTES, WHEEL_MEMBERS, extract_models

    wheel = tmp_path / "mediapipe.whl"
    with zipfile.ZipFile(wheel, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for member in WHEEL_MEMBERS:
            zf.writestr(member, bytes(MAX_MEMBER_BYTES + 1) if "face_landmark" in member else b"model")
    assert wheel.stat().st_size < 200_000
    with pytest.raises(AssetError, match="declares"):
        extract_models(wheel, tmp_path / "out")
    assert not any((tmp_path / "out").glob("face_landmark*"))


def test_odd_headers_and_meta_are_one_line_errors(tmp_path: Path) -> None:
    """Negative or zero-size shapes, a 100,000-deep or non-object ``meta``: AssetError, never a traceback."""
    for name, descr, shape in (("negative", "<f8", "(-1, -1)"), ("zero_size", "|V0", "(10000000000,)")):
        header = f"{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}"
        raw = header.encode().ljust(117) + b"\n"
        data = b"\x93NUMPY\x01\x00" + len(raw).to_bytes(2, "little") + raw + bytes(8)
        (tmp_path / f"{name}.npy").write_bytes(data)
        with pytest.raises(AssetError):
            read_npy(tmp_path / f"{name}.npy")
        with zipfile.ZipFile(tmp_path / f"{name}.npz", "w") as zf:
            zf.writestr("x.npy", data)
        with pytest.raises(AssetError):
            read_npz(tmp_path / f"{name}.npz")
    with zipfile.ZipFile(DEMO / "demo_face_model.npz") as src:
        members = {n: src.read(n) for n in src.namelist()}
    for name, meta in (("deep", "[" * 100_000 + "]" * 100_000), ("list", "[1, 2]")):
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.array(meta))
        path = tmp_path / f"meta_{name}.npz"
        with zipfile.ZipFile(path, "w") as zf:
            for member, data in {**members, "meta.npy": buf.getvalue()}.items():
                zf.writestr(member, data)
        code, err = _install(path, tmp_path)
        assert code == EXIT_ASSET
        _one_error_line(err, path, "'meta'")

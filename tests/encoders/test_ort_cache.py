"""onnxruntime's optimised-model cache (hdtf3d.encoders.ort_cache, issue 25): the cached graph gives the
same outputs bit for bit as a fresh session (so shards do not differ between a machine's first run and
later ones), and a hostile cache folder or file is never used."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from hdtf3d.encoders import ort_cache
from hdtf3d.encoders.backends import open_onnxruntime
from tests.encoders.cache_checks import assert_a_damaged_file_is_remade

DEMO = Path(__file__).resolve().parents[2] / "hdtf3d" / "assets" / "demo" / "encoders"
CPU = ["CPUExecutionProvider"]


def _models() -> list[Path]:
    found = sorted(DEMO.glob("demo_emoca_*.onnx"))
    if not found:
        pytest.skip("demo encoders not built (make setup)")
    return found


def _outputs(path: Path, images: np.ndarray) -> dict[str, np.ndarray]:
    return open_onnxruntime(path, CPU, 2, set()).run(images)


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "hdtf3d" / "ort"


def test_cached_graphs_give_the_same_outputs_bit_for_bit(cache: Path, monkeypatch: pytest.MonkeyPatch,
                                                         tmp_path: Path) -> None:  # fmt: skip
    images = np.random.default_rng(0).random((3, 3, 224, 224), dtype=np.float32)
    for model in _models():  # fp32 and int8 (QDQ) copies of both encoders
        first = _outputs(model, images)  # optimised now, saved
        saved = sorted(cache.glob("*.onnx"))
        assert saved and not list(cache.glob(".*.tmp"))
        again = _outputs(model, images)  # loaded from the cache
        assert sorted(cache.glob("*.onnx")) == saved
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "none"))
        os.chmod(tmp_path, 0o755)
        (tmp_path / "none").mkdir(exist_ok=True)
        (tmp_path / "none").chmod(0o777)  # writable by anyone (no sticky bit): no cache at all
        plain = _outputs(model, images)
        monkeypatch.setenv("XDG_CACHE_HOME", str(cache.parent.parent))
        for name in first:
            assert np.array_equal(first[name], again[name]) and np.array_equal(first[name], plain[name])
        for stale in cache.glob("*.onnx"):
            stale.unlink()
    assert not list((tmp_path / "none").rglob("*.onnx"))


def test_a_damaged_cached_file_is_remade(cache: Path) -> None:
    model = _models()[0]
    assert_a_damaged_file_is_remade(cache, "*.onnx", lambda images: _outputs(model, images))


def test_a_hostile_cache_folder_or_file_is_never_used(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    root = tmp_path / "cache" / "hdtf3d"
    root.mkdir(parents=True)
    (root / "ort").symlink_to(elsewhere, target_is_directory=True)
    assert ort_cache.private_dir(root) is None  # a link: not followed, nothing written through it
    (root / "ort").unlink()
    (root / "ort").mkdir(mode=0o700)
    (root / "ort").chmod(0o770)
    assert ort_cache.private_dir(root) is None  # writable by the group
    (root / "ort").chmod(0o700)
    assert ort_cache.private_dir(root) == root / "ort"
    secret = elsewhere / "secret.onnx"
    secret.write_bytes(b"x" * 10)
    (root / "ort" / "k.onnx").symlink_to(secret)
    assert not ort_cache.usable_file(root / "ort" / "k.onnx")  # a link to a file: not opened
    os.mkfifo(root / "ort" / "f.onnx")
    assert not ort_cache.usable_file(root / "ort" / "f.onnx")  # a FIFO: never opened
    (root / "ort" / "e.onnx").write_bytes(b"")
    assert not ort_cache.usable_file(root / "ort" / "e.onnx") and not ort_cache.usable_file(root / "x")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    model = _models()[0]
    key = ort_cache.cache_key(__import__("hdtf3d.encoders.int8", fromlist=["x"]).file_sha256(model),
                              __import__("onnxruntime").__version__, "as stored", CPU)  # fmt: skip
    (root / "ort" / f"{key}.onnx").symlink_to(secret)
    _outputs(model, np.zeros((1, 3, 224, 224), dtype=np.float32))  # the link is replaced, not followed
    assert secret.read_bytes() == b"x" * 10 and not (root / "ort" / f"{key}.onnx").is_symlink()


def test_the_key_names_model_runtime_precision_providers_and_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    base = ort_cache.cache_key("a" * 64, "1.20.0", "as stored", CPU)
    assert len({base, ort_cache.cache_key("b" * 64, "1.20.0", "as stored", CPU),
                ort_cache.cache_key("a" * 64, "1.21.0", "as stored", CPU),
                ort_cache.cache_key("a" * 64, "1.20.0", "fp16", CPU),
                ort_cache.cache_key("a" * 64, "1.20.0", "as stored", ["CUDAExecutionProvider", *CPU])}) == 5
    monkeypatch.setattr(ort_cache, "cpu_signature", lambda: "another cpu")
    assert ort_cache.cache_key("a" * 64, "1.20.0", "as stored", CPU) != base  # another CPU: another file


def test_an_unwritable_cache_gives_a_plain_session(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    model = _models()[0]
    images = np.random.default_rng(2).random((1, 3, 224, 224), dtype=np.float32)
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache.parent.parent / "unused"))
    plain = _outputs(model, images)  # a fresh cache folder, as the reference
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache.parent.parent))
    # the optimised graph cannot be written (as on a full disk): onnxruntime refuses the session
    monkeypatch.setattr(ort_cache, "temp_path", lambda folder, key: folder / "no-such-dir" / f"{key}.tmp")
    got = _outputs(model, images)
    assert not list(cache.rglob("*.onnx")) and not list(cache.rglob("*.tmp"))  # nothing cached, nothing left
    for name in plain:
        assert np.array_equal(plain[name], got[name])

"""OpenVINO's compiled-model cache (hdtf3d.encoders.backends._compiled_openvino, issue 25): a blob imported
from the cache gives the same outputs bit for bit as a fresh compile (so shards do not differ between a
machine's first run and later ones), a damaged blob is remade, a planted link is never followed."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from hdtf3d.encoders import ort_cache
from hdtf3d.encoders.backends import open_openvino, openvino_config
from hdtf3d.encoders.int8 import file_sha256
from tests.encoders.cache_checks import assert_a_damaged_file_is_remade

pytest.importorskip("openvino")

DEMO = Path(__file__).resolve().parents[2] / "hdtf3d" / "assets" / "demo" / "encoders"


def _int8_model() -> Path:
    path = DEMO / "demo_emoca_coarse.int8.onnx"
    if not path.is_file():
        pytest.skip("demo int8 encoders not built (make setup)")
    return path


def _outputs(path: Path, images: np.ndarray) -> dict[str, np.ndarray]:
    return open_openvino(path, "int8", 2, set()).run(images)


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "hdtf3d" / "openvino"


def test_an_imported_blob_gives_the_same_outputs_bit_for_bit(
    cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    model = _int8_model()
    images = np.random.default_rng(0).random((3, 3, 224, 224), dtype=np.float32)
    first = _outputs(model, images)  # compiled now, exported
    (saved,) = cache.glob("*.blob")
    assert not list(cache.glob(".*.tmp"))
    stamp = saved.stat().st_mtime_ns
    again = _outputs(model, images)  # imported from the cache
    assert saved.stat().st_mtime_ns == stamp  # read, not written again
    os.chmod(tmp_path, 0o755)
    (tmp_path / "open").mkdir()
    (tmp_path / "open").chmod(0o777)  # writable by anyone (no sticky bit): no cache at all
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "open"))
    plain = _outputs(model, images)
    assert not list((tmp_path / "open").rglob("*.blob"))
    for name in first:
        assert np.array_equal(first[name], again[name]) and np.array_equal(first[name], plain[name])


def test_a_damaged_blob_is_remade(cache: Path) -> None:
    model = _int8_model()
    assert_a_damaged_file_is_remade(cache, "*.blob", lambda images: _outputs(model, images))


def test_a_planted_link_is_replaced_not_followed(cache: Path, tmp_path: Path) -> None:
    model = _int8_model()
    config = openvino_config("int8", 2)
    import json

    import openvino as ov

    cache.mkdir(parents=True, mode=0o700)
    key = ort_cache.cache_key(file_sha256(model), ov.__version__, "int8",
                              ["openvino:CPU", json.dumps(config, sort_keys=True)])  # fmt: skip
    secret = tmp_path / "secret"
    secret.write_bytes(b"x" * 10)
    (cache / f"{key}.blob").symlink_to(secret)
    _outputs(model, np.zeros((1, 3, 224, 224), dtype=np.float32))
    assert secret.read_bytes() == b"x" * 10 and not (cache / f"{key}.blob").is_symlink()


def test_other_properties_get_another_blob(cache: Path) -> None:
    model = _int8_model()
    images = np.zeros((1, 3, 224, 224), dtype=np.float32)
    open_openvino(model, "int8", 2, set()).run(images)
    open_openvino(model, "int8", 1, set()).run(images)  # INFERENCE_NUM_THREADS is in the key
    assert len(list(cache.glob("*.blob"))) == 2


def test_read_private_reads_only_a_regular_file_of_this_user(tmp_path: Path) -> None:
    folder = tmp_path / "c"
    folder.mkdir(mode=0o700)
    good = folder / "k.blob"
    good.write_bytes(b"compiled")
    assert ort_cache.read_private(good) == b"compiled"
    secret = tmp_path / "secret"
    secret.write_bytes(b"x" * 10)
    (folder / "link.blob").symlink_to(secret)
    os.mkfifo(folder / "fifo.blob")
    (folder / "empty.blob").write_bytes(b"")
    for name in ("link.blob", "fifo.blob", "empty.blob", "missing.blob"):
        assert ort_cache.read_private(folder / name) is None, name  # a FIFO does not block either

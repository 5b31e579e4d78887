"""FLAME .pkl (chumpy-style, without chumpy) and .npz loading, validation, restricted unpickling."""

from __future__ import annotations

import os
import pickle
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp

from hdtf3d.errors import AssetError
from hdtf3d.face_model.flame import (
    FLAME_NUM_FACES,
    FLAME_NUM_VERTICES,
    FaceModelData,
    face_model_arrays,
    load_face_model,
    save_face_model_npz,
)
from hdtf3d.face_model.pickle_io import restricted_loads


def _fake_chumpy() -> tuple[dict[str, types.ModuleType], type]:
    """A stand-in ``chumpy`` package whose Ch pickles like the real one (state dict with 'x')."""
    pkg, ch = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x: np.ndarray) -> None:
            self.x = x
            self._dirty_vars = {"x"}
            self._itr = None
            self._depends_on_deps: dict[str, object] = {}
            self._make_dense = False

        def __getstate__(self) -> dict[str, object]:
            return dict(self.__dict__)

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    ch.Ch = Ch  # type: ignore[attr-defined]
    pkg.ch = ch  # type: ignore[attr-defined]
    return {"chumpy": pkg, "chumpy.ch": ch}, Ch


def _flame_raw(rng: np.random.Generator) -> dict[str, np.ndarray]:
    v = FLAME_NUM_VERTICES
    w = rng.random((v, 5)).astype(np.float32)
    jr = rng.random((5, v))
    return {
        "v_template": rng.normal(size=(v, 3)) * 0.05,
        "f": rng.integers(0, v, size=(FLAME_NUM_FACES, 3)).astype(np.uint32),
        "shapedirs": (rng.normal(size=(v, 3, 400)) * 1e-3).astype(np.float32),
        "posedirs": (rng.normal(size=(v, 3, 36)) * 1e-3).astype(np.float32),
        "J_regressor": jr / jr.sum(1, keepdims=True),
        "kintree_table": np.array([[2**32 - 1, 0, 1, 1, 1], [0, 1, 2, 3, 4]], dtype=np.int64),
        "weights": (w / w.sum(1, keepdims=True)).astype(np.float64),
    }


@pytest.fixture(scope="module")
def flame_pkl(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict[str, np.ndarray]]:
    """FLAME-shaped pickles (protocol 2 and 0) with chumpy Ch values and a scipy csc regressor."""
    raw = _flame_raw(np.random.default_rng(0))
    mods, ch_cls = _fake_chumpy()
    obj: dict[str, Any] = dict(raw)
    obj["v_template"] = ch_cls(raw["v_template"])
    obj["shapedirs"] = ch_cls(raw["shapedirs"])
    obj["J_regressor"] = sp.csc_matrix(raw["J_regressor"])
    obj["bs_style"], obj["bs_type"] = "lbs", "lrotmin"
    out = tmp_path_factory.mktemp("flame")
    paths = (out / "generic_model.pkl", out / "generic_model_p0.pkl")
    sys.modules.update(mods)
    try:
        paths[0].write_bytes(pickle.dumps(obj, protocol=2))
        small = {k: obj[k] for k in ("v_template", "bs_style")}  # protocol 0 (copy_reg._reconstructor)
        paths[1].write_bytes(pickle.dumps(small, protocol=0))
    finally:
        for name in mods:
            del sys.modules[name]
    return paths[0], paths[1], raw


def test_chumpy_pickle_loads_without_chumpy(flame_pkl: tuple[Path, Path, dict[str, np.ndarray]]) -> None:
    path, _, raw = flame_pkl
    assert "chumpy" not in sys.modules
    data = load_face_model(path)
    assert not data.is_demo and data.name == "FLAME"
    np.testing.assert_array_equal(data.v_template, raw["v_template"])
    np.testing.assert_array_equal(data.shapedirs, raw["shapedirs"][..., :300])
    np.testing.assert_array_equal(data.exprdirs, raw["shapedirs"][..., 300:])
    np.testing.assert_allclose(data.j_regressor, raw["J_regressor"], rtol=0, atol=0)
    np.testing.assert_array_equal(data.parents, [-1, 0, 1, 1, 1])
    assert data.posedirs.shape == (36, FLAME_NUM_VERTICES * 3)
    # smplx layout: posedirs[p, 3*v + k] == raw[v, k, p]
    np.testing.assert_array_equal(data.posedirs[7].reshape(-1, 3), raw["posedirs"][:, :, 7])
    assert "chumpy" not in sys.modules


def test_protocol0_chumpy_pickle(flame_pkl: tuple[Path, Path, dict[str, np.ndarray]]) -> None:
    _, path, raw = flame_pkl
    from hdtf3d.face_model.pickle_io import as_array, restricted_load

    obj = restricted_load(path)
    np.testing.assert_array_equal(as_array(obj["v_template"]), raw["v_template"])
    assert obj["bs_style"] == "lbs"


def test_npz_roundtrip(tiny: FaceModelData, tmp_path: Path) -> None:
    out = tmp_path / "model.npz"
    save_face_model_npz(tiny, out, meta={"source": "test"})
    back = load_face_model(out)
    assert back.is_demo and back.name == "tiny"
    for key, arr in face_model_arrays(tiny).items():
        np.testing.assert_allclose(face_model_arrays(back)[key], arr, rtol=1e-15, atol=0, err_msg=key)
    first = out.read_bytes()
    save_face_model_npz(tiny, out, meta={"source": "test"})
    assert out.read_bytes() == first  # reproducible bytes


class _Evil:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


class _EvalEvil:
    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (eval, ("1+1",))


def test_malicious_pickle_is_refused_and_nothing_runs(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    for payload in ({"v_template": _Evil(marker)}, [_EvalEvil()]):
        path = tmp_path / "evil.pkl"
        path.write_bytes(pickle.dumps(payload, protocol=2))
        with pytest.raises(AssetError, match="forbidden global") as err:
            load_face_model(path)
        assert str(path) in str(err.value)
    assert not marker.exists()
    # the restricted reconstructor refuses non-holder classes even though copy_reg is allowed
    bad = b"ccopy_reg\n_reconstructor\n(c__builtin__\nobject\nc__builtin__\nobject\nNtR."
    with pytest.raises(AssetError, match="cannot unpickle"):
        restricted_loads(bad, tmp_path / "bad.pkl")


def _tiny_arrays(tiny: FaceModelData, demo: bool = True) -> dict[str, Any]:
    arrays: dict[str, Any] = dict(face_model_arrays(tiny))
    if demo:
        arrays["meta"] = np.array('{"is_demo": true}')
    return arrays


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda a: a.pop("weights"), "missing keys"),
        (lambda a: a.update(shapedirs=a["shapedirs"][..., :399]), "shapedirs must be"),
        (lambda a: a.update(weights=a["weights"] * 2), "sum to 1"),
        (lambda a: a.update(posedirs=a["posedirs"][..., :27]), "posedirs must be"),
        (lambda a: a.update(J_regressor=a["J_regressor"][:4]), "J_regressor must be"),
        (lambda a: a.update(f=a["f"] + 100), "out of range"),
        (lambda a: a.update(kintree_table=a["kintree_table"][:, ::-1]), "not a tree"),
        (lambda a: a.update(meta=np.array("{oops")), "not valid JSON"),
    ],
)
def test_wrong_shapes_raise_asset_error(tmp_path: Path, tiny: FaceModelData, mutate, reason: str) -> None:  # type: ignore[no-untyped-def]
    arrays = _tiny_arrays(tiny)
    mutate(arrays)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(AssetError, match=reason) as err:
        load_face_model(path)
    assert err.value.path == str(path)


def test_real_flame_sizes_are_enforced(tmp_path: Path, tiny: FaceModelData) -> None:
    """Without ``is_demo`` a model must have FLAME's 5023 vertices and 9976 faces."""
    path = tmp_path / "notflame.npz"
    np.savez(path, **_tiny_arrays(tiny, demo=False))
    with pytest.raises(AssetError, match="5023 vertices"):
        load_face_model(path)
    arrays = _tiny_arrays(tiny, demo=False)
    arrays["v_template"] = np.zeros((FLAME_NUM_VERTICES, 3))
    np.savez(path, **arrays)
    with pytest.raises(AssetError, match="9976 faces"):
        load_face_model(path)


def test_missing_and_corrupt_files(tmp_path: Path, tiny: FaceModelData) -> None:
    with pytest.raises(AssetError, match="not found") as err:
        load_face_model(tmp_path / "nope.npz")
    assert "nope.npz" in str(err.value)
    good = tmp_path / "tiny.npz"
    save_face_model_npz(tiny, good)
    assert load_face_model(good).is_demo
    for name, blob in (("trunc.npz", good.read_bytes()[:200]), ("junk.pkl", b"\x80\x02garbage")):
        path = tmp_path / name
        path.write_bytes(blob)
        with pytest.raises(AssetError) as err:
            load_face_model(path)
        assert name in str(err.value)
    with pytest.raises(AssetError, match=r"\.pkl or \.npz"):
        (tmp_path / "m.txt").write_text("x")
        load_face_model(tmp_path / "m.txt")


def test_protocol5_pickle_loads(tmp_path: Path) -> None:
    """Python 3.8+ writes numpy arrays with protocol 5 via numpy._core.numeric._frombuffer."""
    raw = _flame_raw(np.random.default_rng(1))
    mods, ch_cls = _fake_chumpy()
    obj: dict[str, Any] = dict(raw)
    obj["v_template"] = ch_cls(raw["v_template"])
    obj["J_regressor"] = sp.csc_matrix(raw["J_regressor"])
    path = tmp_path / "generic_model_p5.pkl"
    sys.modules.update(mods)
    try:
        path.write_bytes(pickle.dumps(obj, protocol=5))
    finally:
        for name in mods:
            del sys.modules[name]
    assert b"_frombuffer" in path.read_bytes()
    data = load_face_model(path)
    np.testing.assert_array_equal(data.v_template, raw["v_template"])
    np.testing.assert_array_equal(data.shapedirs, raw["shapedirs"][..., :300])
    np.testing.assert_allclose(data.j_regressor, raw["J_regressor"], rtol=0, atol=0)
    data.v_template[0, 0] += 1.0  # a writable copy, not a view of the pickle's bytes


def test_j_regressor_checked_by_joint_position_not_row_sums(tmp_path: Path, tiny: FaceModelData) -> None:
    """Rows that do not sum to 1 are accepted (FLAME does not promise it); far-away joints are refused."""
    arrays = _tiny_arrays(tiny)
    arrays["J_regressor"] = arrays["J_regressor"] * 1.02  # joints 2 % further from the origin
    np.savez(tmp_path / "scaled.npz", **arrays)
    assert load_face_model(tmp_path / "scaled.npz").j_regressor.sum(1) == pytest.approx(1.02)
    arrays["J_regressor"] = arrays["J_regressor"] * 50.0
    np.savez(tmp_path / "far.npz", **arrays)
    with pytest.raises(AssetError, match="far outside the template"):
        load_face_model(tmp_path / "far.npz")

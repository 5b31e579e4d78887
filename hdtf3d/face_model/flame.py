"""FLAME-format face models: loading (.pkl / .npz), validation, and the numpy / torch forward pass.

File layout (FLAME's own key names, shared by real FLAME pickles, their ``.npz`` equivalent and the
demo model): ``v_template (V,3)``, ``f (F,3)``, ``shapedirs (V,3,400)`` = 300 shape + 100 expression
components, ``posedirs (V,3,36)``, ``J_regressor (5,V)`` (scipy sparse in pickles, dense in npz),
``kintree_table (2,5)`` (row 0 = parents), ``weights (V,5)``; npz files may add ``meta``, a JSON
string (``name``, ``is_demo``, ...). Joints: 0 global, 1 neck, 2 jaw, 3 left eye, 4 right eye.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from hdtf3d.array_files import read_npz
from hdtf3d.errors import AssetError
from hdtf3d.face_model import lbs
from hdtf3d.face_model.pickle_io import as_array, restricted_load

FLAME_NUM_VERTICES = 5023
FLAME_NUM_FACES = 9976
NUM_JOINTS = 5
NUM_SHAPE_BASIS = 300
NUM_EXPR_BASIS = 100
JOINT_NAMES = ("global", "neck", "jaw", "eye_left", "eye_right")

MAX_META_CHARS = 1 << 20  #: the ``meta`` JSON string of an .npz model (a few hundred bytes in practice)
_REQUIRED_KEYS = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "kintree_table", "weights")


@dataclass(frozen=True)
class FaceModelData:
    """A loaded face model (float64 arrays, smplx layout).

    v_template: ``(V, 3)`` rest template, metres. faces: ``(F, 3)`` int64 vertex ids.
    shapedirs: ``(V, 3, S)`` identity basis. exprdirs: ``(V, 3, E)`` expression basis.
    posedirs: ``(36, V*3)`` pose correctives. j_regressor: ``(5, V)``. parents: ``(5,)`` int64 (-1 root).
    lbs_weights: ``(V, 5)``. name: model name. is_demo: True for the openly licensed demo model.
    """

    v_template: np.ndarray
    faces: np.ndarray
    shapedirs: np.ndarray
    exprdirs: np.ndarray
    posedirs: np.ndarray
    j_regressor: np.ndarray
    parents: np.ndarray
    lbs_weights: np.ndarray
    name: str
    is_demo: bool

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])


def _read_raw(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Raw key -> value mapping and the ``meta`` dict of a .pkl or .npz model file."""
    if not path.is_file():
        raise AssetError(path, "face model file not found")
    if path.suffix == ".pkl":
        raw = restricted_load(path)
        if not isinstance(raw, dict):
            raise AssetError(path, f"expected a pickled dict, got {type(raw).__name__}")
        return raw, {}
    if path.suffix == ".npz":
        raw = read_npz(path)  # declared sizes checked against the file and a limit before reading
        meta: dict[str, Any] = {}
        if "meta" in raw:
            text = str(raw.pop("meta"))
            try:
                parsed = json.loads(text) if len(text) <= MAX_META_CHARS else None
            except (ValueError, RecursionError) as exc:  # JSONDecodeError, or nested too deep
                raise AssetError(path, f"'meta' is not valid JSON: {type(exc).__name__}: {exc}") from exc
            if not isinstance(parsed, dict):
                raise AssetError(path, f"'meta' must be a JSON object of at most {MAX_META_CHARS} characters")
            meta = parsed
        return raw, meta
    raise AssetError(path, "face model must be a .pkl or .npz file")


def _array(path: Path, raw: dict[str, Any], key: str) -> np.ndarray:
    try:
        return as_array(raw[key])
    except (ValueError, KeyError, TypeError, IndexError, AttributeError, MemoryError, RecursionError) as exc:
        raise AssetError(path, f"key '{key}' is not an array: {type(exc).__name__}: {exc}") from exc


def _check(path: Path, cond: bool, reason: str) -> None:
    if not cond:
        raise AssetError(path, reason)


def _validate(path: Path, a: dict[str, np.ndarray], is_demo: bool) -> None:
    """Check shapes and internal consistency; real FLAME must also have FLAME's sizes."""
    v = a["v_template"]
    _check(path, v.ndim == 2 and v.shape[1] == 3, f"v_template must be (V,3), got {v.shape}")
    n = v.shape[0]
    if not is_demo:
        _check(path, n == FLAME_NUM_VERTICES, f"FLAME has {FLAME_NUM_VERTICES} vertices, file has {n}")
        nf = a["f"].shape[0]
        _check(path, nf == FLAME_NUM_FACES, f"FLAME has {FLAME_NUM_FACES} faces, file has {nf}")
    f = a["f"]
    _check(path, f.ndim == 2 and f.shape[1] == 3, f"f must be (F,3), got {f.shape}")
    _check(path, f.size > 0 and f.min() >= 0 and f.max() < n, "face indices out of range")
    nb = NUM_SHAPE_BASIS + NUM_EXPR_BASIS
    sd = a["shapedirs"]
    _check(
        path, sd.shape == (n, 3, nb), f"shapedirs must be ({n},3,{nb}) (300 shape + 100 expr), got {sd.shape}"
    )
    pd = a["posedirs"]
    npose = (NUM_JOINTS - 1) * 9
    _check(path, pd.shape == (n, 3, npose), f"posedirs must be ({n},3,{npose}), got {pd.shape}")
    jr = a["J_regressor"]
    _check(path, jr.shape == (NUM_JOINTS, n), f"J_regressor must be ({NUM_JOINTS},{n}), got {jr.shape}")
    kt = a["kintree_table"]
    _check(path, kt.shape == (2, NUM_JOINTS), f"kintree_table must be (2,{NUM_JOINTS}), got {kt.shape}")
    w = a["weights"]
    _check(path, w.shape == (n, NUM_JOINTS), f"weights must be ({n},{NUM_JOINTS}), got {w.shape}")
    for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights"):
        _check(path, bool(np.isfinite(a[key]).all()), f"{key} has non-finite values")
    _check(path, bool(np.abs(w.sum(1) - 1.0).max() < 1e-3), "skinning weights do not sum to 1 per vertex")
    _check_joints(path, jr, v)


def _check_joints(path: Path, jr: np.ndarray, v: np.ndarray) -> None:
    """The regressed rest joints lie near the template: inside its bounding box grown by half its size.

    Not "rows sum to 1": FLAME's code (``vertices2joints``, as in smplx) only multiplies the regressor
    with the vertices and nothing in FLAME's sources states that normalisation, so we do not assume
    it; a regressor that puts a joint far away from the head is broken whatever its rows sum to.
    """
    joints = np.asarray(jr, np.float64) @ np.asarray(v, np.float64)
    lo, hi = v.min(0), v.max(0)
    grow = 0.5 * (hi - lo)
    far = ~((joints >= lo - grow) & (joints <= hi + grow)).all(1)
    if far.any():
        names = [JOINT_NAMES[j] for j in np.flatnonzero(far) if j < len(JOINT_NAMES)]
        raise AssetError(path, f"J_regressor puts joints {names} far outside the template mesh")


def _parents(kintree: np.ndarray) -> np.ndarray:
    """Row 0 of the kintree table as int64, root -1 (FLAME stores it as uint32 max)."""
    parents = kintree[0].astype(np.int64)
    parents[0] = -1
    return parents


def load_face_model(path: Path | str) -> FaceModelData:
    """Load and validate a FLAME ``.pkl`` (chumpy-free) or ``.npz`` face model.

    Raises AssetError(path, reason) for a missing, corrupt, incomplete or wrongly shaped file.
    """
    path = Path(path)
    raw, meta = _read_raw(path)
    missing = [k for k in _REQUIRED_KEYS if k not in raw]
    _check(path, not missing, f"missing keys {missing}")
    a = {k: _array(path, raw, k) for k in _REQUIRED_KEYS}
    is_demo = bool(meta.get("is_demo", False))
    _validate(path, a, is_demo)
    parents = _parents(a["kintree_table"])
    _check(path, all(0 <= parents[j] < j for j in range(1, NUM_JOINTS)), "kintree_table is not a tree")
    n = a["v_template"].shape[0]
    sd = a["shapedirs"].astype(np.float64)
    weights = a["weights"].astype(np.float64)  # renormalised: float32 files sum to 1 only to ~1e-7
    return FaceModelData(
        v_template=a["v_template"].astype(np.float64),
        faces=a["f"].astype(np.int64),
        shapedirs=np.ascontiguousarray(sd[..., :NUM_SHAPE_BASIS]),
        exprdirs=np.ascontiguousarray(sd[..., NUM_SHAPE_BASIS:]),
        posedirs=a["posedirs"].astype(np.float64).reshape(n * 3, -1).T.copy(),
        j_regressor=a["J_regressor"].astype(np.float64),
        parents=parents,
        lbs_weights=weights / weights.sum(1, keepdims=True),
        name=str(meta.get("name", "FLAME")),
        is_demo=is_demo,
    )


def face_model_arrays(data: FaceModelData) -> dict[str, np.ndarray]:
    """The FLAME-keyed arrays of ``data`` (inverse of the layout conversion in load_face_model)."""
    n = data.num_vertices
    kintree = np.stack([data.parents, np.arange(NUM_JOINTS)]).astype(np.int64)
    return {
        "v_template": data.v_template,
        "f": data.faces,
        "shapedirs": np.concatenate([data.shapedirs, data.exprdirs], axis=-1),
        "posedirs": data.posedirs.T.reshape(n, 3, -1),
        "J_regressor": data.j_regressor,
        "kintree_table": kintree,
        "weights": data.lbs_weights,
    }


def save_face_model_npz(
    data: FaceModelData, path: Path | str, meta: dict[str, Any] | None = None, float32: bool = False
) -> None:
    """Write ``data`` as an .npz with FLAME key names plus a ``meta`` JSON string.

    ``meta`` defaults to ``{"name": data.name, "is_demo": data.is_demo}``; ``float32`` halves the size.
    """
    arrays: dict[str, Any] = dict(face_model_arrays(data))
    if float32:
        arrays = {k: (v.astype(np.float32) if v.dtype == np.float64 else v) for k, v in arrays.items()}
    full_meta = {"name": data.name, "is_demo": data.is_demo, **(meta or {})}
    write_npz(Path(path), {"meta": np.array(json.dumps(full_meta, sort_keys=True)), **arrays})


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write a compressed .npz byte-for-byte reproducibly (fixed zip timestamps), atomically."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in sorted(arrays):
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(arrays[key]), allow_pickle=False)
            zf.writestr(info, member.getvalue())
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


ArrayT = TypeVar("ArrayT")


@dataclass(frozen=True)
class FaceModelOutput(Generic[ArrayT]):
    """vertices ``(B, V, 3)`` and posed joints ``(B, 5, 3)`` (numpy arrays or torch tensors)."""

    vertices: ArrayT
    joints: ArrayT


_POSE_NAMES = ("pose_global", "pose_neck", "pose_jaw", "pose_eye_left", "pose_eye_right")

Padder = Callable[[Any, int, int, str], Any]  # (value | None, width, batch, name) -> (batch, width)


def pack_params(
    pad: Padder, cat: Callable[[list[Any]], Any], n_shape: int, n_expr: int, params: dict[str, Any]
) -> tuple[Any, Any]:
    """Forward-pass inputs -> (coeffs ``(B, n_shape+n_expr)``, pose ``(B, 15)``) for :func:`lbs.lbs`.

    ``params`` maps ``shape``, ``expression`` and the ``pose_*`` names to ``(B, n)`` arrays or None;
    ``pad`` zero-fills missing inputs and zero-pads short ones, ``cat`` concatenates along axis 1.
    """
    sizes = {int(v.shape[0]) for v in params.values() if v is not None}
    if len(sizes) > 1:
        raise ValueError(f"inconsistent batch sizes {sorted(sizes)}")
    b = sizes.pop() if sizes else 1
    coeffs = cat(
        [pad(params["shape"], n_shape, b, "shape"), pad(params["expression"], n_expr, b, "expression")]
    )
    pose = cat([pad(params[k], 3, b, k) for k in _POSE_NAMES])
    return coeffs, pose


def check_width(value_shape: tuple[int, ...], n: int, what: str) -> None:
    """Raise ValueError unless a parameter array is ``(B, <= n)``."""
    if len(value_shape) != 2 or value_shape[1] > n:
        raise ValueError(f"{what} must be (B, <= {n}), got {tuple(value_shape)}")


def check_sizes(data: FaceModelData, n_shape: int, n_expr: int) -> None:
    """Raise ValueError unless the model has at least ``n_shape`` / ``n_expr`` components."""
    if not (0 < n_shape <= data.shapedirs.shape[2] and 0 < n_expr <= data.exprdirs.shape[2]):
        raise ValueError(f"n_shape/n_expr {n_shape}/{n_expr} exceed the model's bases")


def _pad_np(value: np.ndarray | None, n: int, b: int, what: str) -> np.ndarray:
    if value is None:
        return np.zeros((b, n))
    value = np.asarray(value, dtype=np.float64)
    check_width(value.shape, n, what)
    return np.pad(value, ((0, 0), (0, n - value.shape[1])))


class FaceModel:
    """Numpy FLAME forward pass (float64) using the first ``n_shape`` / ``n_expr`` components."""

    def __init__(self, data: FaceModelData, n_shape: int = 100, n_expr: int = 50) -> None:
        check_sizes(data, n_shape, n_expr)
        self.data, self.n_shape, self.n_expr = data, n_shape, n_expr
        self.dirs = np.concatenate([data.shapedirs[..., :n_shape], data.exprdirs[..., :n_expr]], axis=-1)

    def forward(
        self,
        shape: np.ndarray | None = None,
        expression: np.ndarray | None = None,
        pose_global: np.ndarray | None = None,
        pose_neck: np.ndarray | None = None,
        pose_jaw: np.ndarray | None = None,
        pose_eye_left: np.ndarray | None = None,
        pose_eye_right: np.ndarray | None = None,
    ) -> FaceModelOutput[np.ndarray]:
        """Shape ``(B, <=n_shape)``, expression ``(B, <=n_expr)``, poses ``(B, 3)`` axis-angle.

        Missing inputs are zeros; short coefficient vectors are zero-padded.
        """
        params = {
            "shape": shape,
            "expression": expression,
            "pose_global": pose_global,
            "pose_neck": pose_neck,
            "pose_jaw": pose_jaw,
            "pose_eye_left": pose_eye_left,
            "pose_eye_right": pose_eye_right,
        }
        coeffs, pose = pack_params(
            _pad_np, lambda xs: np.concatenate(xs, axis=1), self.n_shape, self.n_expr, params
        )
        d = self.data
        verts, joints = lbs.lbs(
            coeffs, pose, d.v_template, self.dirs, d.posedirs, d.j_regressor, d.parents, d.lbs_weights
        )
        return FaceModelOutput(vertices=verts, joints=joints)

    __call__ = forward


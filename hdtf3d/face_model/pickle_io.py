"""Restricted unpickling of FLAME / DECA pickles without chumpy, and without running foreign code.

FLAME's ``generic_model.pkl`` (Python 2 era) holds numpy arrays, ``scipy.sparse`` matrices and
``chumpy`` objects. A normal ``pickle.load`` would import and call whatever globals the file names;
:class:`RestrictedUnpickler` resolves only an allow-list:

* numpy array reconstruction (``_reconstruct``, ``ndarray``, ``dtype``, ``scalar``, and
  ``numeric._frombuffer``, how numpy pickles arrays with protocol 5, e.g. a FLAME file re-saved by a
  recent Python; ours rebuilds the array from the pickled bytes with ``np.frombuffer``);
* ``scipy.sparse`` csc/csr/coo matrix classes, mapped to :class:`SparseHolder` (no scipy code runs
  while unpickling; :meth:`SparseHolder.to_dense` rebuilds the matrix from its stored arrays);
* any ``chumpy.*`` class, mapped to a :class:`ChumpyHolder` subclass that just keeps the pickled
  state dict (a plain ``Ch`` stores its value under ``'x'``);
* ``copy_reg._reconstructor`` (protocol 0/1 object creation) restricted to the holder classes,
  ``object`` / ``set`` / ``frozenset`` from builtins, and ``_codecs.encode`` (how Python 3 writes
  bytes in protocol 2).

Every other global raises :class:`~hdtf3d.errors.AssetError` naming the file, before anything runs.
"""

from __future__ import annotations

import _codecs
import io
import math
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from hdtf3d.array_files import MAX_ARRAY_BYTES, read_npy
from hdtf3d.errors import AssetError


class SparseHolder:
    """Stand-in for a pickled ``scipy.sparse`` matrix: keeps its state (data/indices/indptr/shape)."""

    format_name = "csc"

    def __setstate__(self, state: Any) -> None:
        self.state = state if isinstance(state, dict) else {"_raw": state}

    def to_dense(self) -> np.ndarray:
        """The matrix as a dense float64 array ``(rows, cols)``."""
        import scipy.sparse as sp

        s: dict[str, Any] = self.state
        shape = tuple(int(n) for n in (s.get("_shape") or s.get("shape") or ()))
        if len(shape) != 2:
            raise ValueError("sparse matrix without a 2-d shape")
        if min(shape) < 0 or shape[0] * shape[1] * 8 > MAX_ARRAY_BYTES:
            raise ValueError(f"sparse matrix of shape {shape} is larger than the limit when dense")
        fmt = str(s.get("format", self.format_name))
        if fmt in ("csc", "csr"):
            cls = sp.csc_matrix if fmt == "csc" else sp.csr_matrix
            parts = tuple(_bounded_asarray(s[k]) for k in ("data", "indices", "indptr"))
            mat = cls(parts, shape=shape)
        elif fmt == "coo":
            rows, cols = (_bounded_asarray(s["row"]), _bounded_asarray(s["col"]))
            mat = sp.coo_matrix((_bounded_asarray(s["data"]), (rows, cols)), shape=shape)
        else:
            raise ValueError(f"unsupported sparse format {fmt!r}")
        return np.asarray(mat.toarray(), dtype=np.float64)


class ChumpyHolder:
    """Stand-in for a pickled chumpy object; ``chumpy_class`` is the original dotted class name."""

    chumpy_class = "chumpy.ch.Ch"

    def __setstate__(self, state: Any) -> None:
        self.state = state if isinstance(state, dict) else {"_raw": state}

    def to_array(self) -> np.ndarray:
        """Evaluate the object: a leaf ``Ch`` (``'x'``), or a ``reshape``/``transpose`` of one."""
        s = self.state
        if "x" in s and not isinstance(s["x"], ChumpyHolder):
            return _bounded_asarray(s["x"])
        name = self.chumpy_class.rsplit(".", 1)[-1]
        if name == "reshape" and "a" in s:
            return as_array(s["a"]).reshape(s["newshape"])
        if name == "transpose" and "a" in s:
            return np.transpose(as_array(s["a"]), s.get("axes"))
        raise ValueError(f"unsupported chumpy expression {self.chumpy_class}")


MAX_LIST_ITEMS = 10_000_000  #: items of nested lists turned into one array (a pickle can repeat a list)


def _expanded_items(value: Any, memo: dict[int, int], open_ids: set[int], depth: int = 0) -> int:
    """How many leaves ``np.asarray(value)`` would see; each distinct list is walked once (the pickle
    memo lets a few bytes reference one list millions of times)."""
    if not isinstance(value, list | tuple):
        return 1
    key = id(value)
    if key in memo:
        return memo[key]
    if key in open_ids or depth > 64:
        raise ValueError("nested lists that contain themselves or are nested more than 64 deep")
    open_ids.add(key)
    total = 0
    for item in value:
        total += _expanded_items(item, memo, open_ids, depth + 1)
        if total > MAX_LIST_ITEMS:
            raise ValueError(f"nested lists with more than {MAX_LIST_ITEMS} items")
    open_ids.discard(key)
    memo[key] = total
    return total


def _bounded_asarray(value: Any) -> np.ndarray:
    """``np.asarray`` of a pickled value, nested lists/tuples counted first (see :func:`_expanded_items`)."""
    _expanded_items(value, {}, set())
    return np.asarray(value)


def as_array(value: Any) -> np.ndarray:
    """Turn an unpickled value (ndarray, holder, list, number) into a numpy array."""
    if isinstance(value, ChumpyHolder):
        return value.to_array()
    if isinstance(value, SparseHolder):
        return value.to_dense()
    return _bounded_asarray(value)


def _safe_reconstructor(cls: type, base: type, state: Any) -> object:
    """Protocol 0/1 object creation (``copy_reg._reconstructor``), only for the holder classes."""
    if not (isinstance(cls, type) and issubclass(cls, ChumpyHolder | SparseHolder)) or base is not object:
        raise pickle.UnpicklingError(f"refused to reconstruct {cls!r} from {base!r}")
    return object.__new__(cls)


_CHUMPY_CLASSES: dict[str, type] = {}


def _chumpy_class(dotted: str) -> type:
    if dotted not in _CHUMPY_CLASSES:
        _CHUMPY_CLASSES[dotted] = type(dotted.rsplit(".", 1)[-1], (ChumpyHolder,), {"chumpy_class": dotted})
    return _CHUMPY_CLASSES[dotted]


def _sparse_class(fmt: str) -> type:
    return type(f"{fmt}_matrix", (SparseHolder,), {"format_name": fmt})


_SPARSE = {fmt: _sparse_class(fmt) for fmt in ("csc", "csr", "coo")}


def _frombuffer(buffer: Any, dtype: np.dtype, shape: tuple[int, ...], order: str) -> np.ndarray:
    """numpy's protocol-5 array rebuild (``numpy._core.numeric._frombuffer``): a writable copy."""
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise pickle.UnpicklingError(f"refused to rebuild an array of dtype {dtype!r} from a buffer")
    if order not in ("C", "F", "A"):
        raise pickle.UnpicklingError(f"refused array order {order!r}")
    flat = np.frombuffer(memoryview(buffer), dtype=dtype)
    return flat.reshape(shape, order="F" if order == "F" else "C").copy()
_RECONSTRUCT: Any = np.ndarray.__reduce__(np.zeros(1))[0]


def _bounded_reconstruct(subtype: Any, shape: Any, dtype: Any) -> np.ndarray:
    """numpy's ``_reconstruct`` (an empty array that ``__setstate__`` then fills), for plain ndarrays of
    at most the size limit (numpy itself always pickles shape ``(0,)`` here)."""
    if subtype is not np.ndarray:
        raise pickle.UnpicklingError(f"refused to reconstruct an array of type {subtype!r}")
    dims = (shape,) if isinstance(shape, int) else tuple(shape)
    if any(not isinstance(n, int) or n < 0 for n in dims) or math.prod(dims) * 16 > MAX_ARRAY_BYTES:
        raise pickle.UnpicklingError(f"refused to reconstruct an array of shape {shape!r}")
    return _RECONSTRUCT(subtype, shape, dtype)  # type: ignore[no-any-return]


_NUMPY_MODULES = ("numpy", "numpy.core.multiarray", "numpy._core.multiarray", "numpy.core", "numpy._core")


def _allowed(module: str, name: str) -> object | None:
    """The object an allowed global resolves to, or None when it is not allowed."""
    if module.split(".")[0] == "chumpy":
        return _chumpy_class(f"{module}.{name}")
    if module.startswith("scipy.sparse") and name in ("csc_matrix", "csr_matrix", "coo_matrix"):
        return _SPARSE[name[:3]]
    if module in _NUMPY_MODULES:
        table = {
            "_reconstruct": _bounded_reconstruct,
            "ndarray": np.ndarray,
            "dtype": np.dtype,
            "scalar": np.float64(0).__reduce__()[0],
        }
        return table.get(name)
    if module in ("numpy.core.numeric", "numpy._core.numeric") and name == "_frombuffer":
        return _frombuffer
    if module in ("copy_reg", "copyreg") and name == "_reconstructor":
        return _safe_reconstructor
    if module == "_codecs" and name == "encode":  # protocol-2 pickles from Python 3 encode bytes this way
        return _codecs.encode
    if module in ("__builtin__", "builtins"):
        return {"object": object, "set": set, "frozenset": frozenset}.get(name)
    return None


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only the allow-listed globals (see the module docstring)."""

    def __init__(self, file: io.BufferedIOBase | io.BytesIO, source: Path) -> None:
        super().__init__(file, encoding="latin1")
        self.source = source

    def find_class(self, module: str, name: str) -> Any:
        obj = _allowed(module, name)
        if obj is None:
            raise AssetError(self.source, f"pickle refers to a forbidden global {module}.{name}; refused")
        return obj


def restricted_loads(data: bytes, source: Path) -> Any:
    """Unpickle ``data`` (read from ``source``) with :class:`RestrictedUnpickler`.

    Raises AssetError naming ``source`` for forbidden globals and for corrupt data.
    """
    try:
        return RestrictedUnpickler(io.BytesIO(data), source).load()
    except AssetError:
        raise
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a corrupt file
        raise AssetError(source, f"cannot unpickle: {type(exc).__name__}: {exc}") from exc


def restricted_load(path: Path) -> Any:
    """Read and restricted-unpickle the file at ``path``."""
    try:
        if Path(path).stat().st_size > MAX_ARRAY_BYTES:
            raise AssetError(path, f"larger than the limit of {MAX_ARRAY_BYTES >> 20} MiB for a pickle")
        data = Path(path).read_bytes()
    except OSError as exc:
        raise AssetError(path, f"cannot read: {exc.strerror or exc}") from exc
    return restricted_loads(data, Path(path))


def load_pickled_npy(path: Path) -> Any:
    """Load a ``.npy`` holding a pickled object (e.g. ``np.save`` of a dict) without ``allow_pickle``.

    Plain numeric ``.npy`` files are read normally; object arrays go through the restricted
    unpickler. A 0-d object array is unwrapped to its item.
    """
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            fmt = np.lib.format
            read_header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _fortran, dtype = read_header(fh)
            if not dtype.hasobject:
                return read_npy(path)  # declared size checked against the file and a limit
            if Path(path).stat().st_size > MAX_ARRAY_BYTES:
                raise AssetError(path, f"larger than the limit of {MAX_ARRAY_BYTES >> 20} MiB")
            payload = fh.read()
    except OSError as exc:
        raise AssetError(path, f"cannot read: {exc.strerror or exc}") from exc
    except ValueError as exc:
        raise AssetError(path, f"not a .npy file: {exc}") from exc
    obj = restricted_loads(payload, Path(path))
    if isinstance(obj, np.ndarray) and obj.dtype.hasobject and obj.shape == () and shape == ():
        return obj.item()
    return obj

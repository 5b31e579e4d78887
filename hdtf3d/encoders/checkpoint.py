"""Read an EMOCA(-v2) PyTorch-Lightning checkpoint into :class:`~hdtf3d.encoders.emoca.EmocaModules`.

Loading never runs code from the file, and nothing unpickles it with the standard unpickler:

* every file first goes through ``torch.load(weights_only=True)``, torch's allow-list unpickler
  (tensors and plain containers; any other global is refused before anything runs);
* Lightning checkpoints usually also pickle their OmegaConf hyper-parameters, which that refuses. Only
  for a zip checkpoint (what ``torch.save`` has written since PyTorch 1.6) the fallback is an unpickler
  that rebuilds tensors and plain containers and turns every other global into an inert placeholder
  (never imported, never called; it takes the items of pickled dict/list subclasses such as
  ``defaultdict`` or Lightning's ``AttributeDict``). A legacy (non-zip) checkpoint must pass the
  allow-list: torch's legacy reader runs more machinery on the file's pickles, so it is refused instead;
* a zip checkpoint's declared member sizes are checked against the file and a limit
  (:func:`hdtf3d.array_files.check_zip_sizes`) before torch allocates or inflates anything, and
  TorchScript archives (which ``torch.load`` would hand to ``torch.jit.load``) are refused.

Only ``state_dict`` is used.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from hdtf3d.array_files import MAX_CHECKPOINT_BYTES, check_zip_sizes
from hdtf3d.encoders.code_layout import N_COARSE, ExpressionPose, infer_expression_pose
from hdtf3d.encoders.emoca import EmocaModules, ResnetRegressor
from hdtf3d.errors import AssetError

COARSE_KEY = "E_flame"
EXPRESSION_KEY = "E_expression"
_ALLOWED_GLOBALS = {
    ("collections", "OrderedDict"),
    ("torch._utils", "_rebuild_tensor_v2"),
    ("torch._utils", "_rebuild_parameter"),
    ("torch._utils", "_rebuild_parameter_with_state"),
    ("torch._tensor", "_rebuild_from_type_v2"),
    ("torch", "Size"),
    ("torch.nn.parameter", "Parameter"),
}


class _Inert(dict):  # type: ignore[type-arg]
    """Stands in for any class/function a checkpoint references outside the allow-list.

    Pickles of dict and list subclasses (``collections.defaultdict``, Lightning's ``AttributeDict``,
    OmegaConf's containers) fill the new object with SETITEMS / APPENDS after creating it, so the
    placeholder accepts items (a dict) and ``append``/``extend`` (kept aside) and ignores its state.
    """

    def __new__(cls, *args: Any, **kwargs: Any) -> _Inert:
        return super().__new__(cls)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__()

    def append(self, item: Any) -> None:  # NEWOBJ creates without __init__: the list starts here
        self.__dict__.setdefault("appended", []).append(item)

    def extend(self, items: Any) -> None:
        self.__dict__.setdefault("appended", []).extend(items)

    def __setstate__(self, state: Any) -> None:
        pass

    def __reduce__(self) -> Any:  # never re-pickled as its original type
        return (dict, ())


class _InertUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED_GLOBALS or (module == "torch" and name.endswith("Storage")):
            return super().find_class(module, name)
        if module == "torch" and isinstance(getattr(torch, name, None), torch.dtype):
            return getattr(torch, name)
        return type(name, (_Inert,), {"__module__": f"inert.{module}"})


def _inert_load(file: Any, **kwargs: Any) -> Any:
    return _InertUnpickler(file, **kwargs).load()


class _InertPickleModule:
    """The ``pickle_module`` torch.load accepts: every pickle it reads goes through our Unpickler."""

    Unpickler = _InertUnpickler
    load = staticmethod(_inert_load)
    __name__ = "hdtf3d_inert_pickle"


_TORCHSCRIPT_MEMBERS = ("constants.pkl", "code/")


def _zip_checkpoint(path: Path) -> bool:
    """True for a zip checkpoint (sizes checked, TorchScript refused); False for a legacy file."""
    if not zipfile.is_zipfile(path):
        return False
    check_zip_sizes(path, MAX_CHECKPOINT_BYTES)
    with zipfile.ZipFile(path) as zf:
        if any(f"/{m}" in f"/{n}" for n in zf.namelist() for m in _TORCHSCRIPT_MEMBERS):
            raise AssetError(path, "a TorchScript archive, not a checkpoint (it would run its code); refused")
    return True


def torch_load_reason(exc: BaseException) -> str:
    """The informative line of a ``torch.load`` error: without torch's advice to retry with
    ``weights_only=False`` (which would run the file's code) or its documentation links."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    noise = ("Weights only load failed", "Check the documentation", "Please file an issue")
    kept = [ln for ln in lines if not ln.startswith(noise)]
    return (kept[0] if kept else type(exc).__name__)[:300]


def read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """The tensors of a checkpoint's ``state_dict`` (or of a bare state dict), loaded on CPU."""
    if not path.is_file():
        raise AssetError(path, "checkpoint not found")
    try:
        is_zip = _zip_checkpoint(path)
    except (OSError, zipfile.BadZipFile) as exc:
        raise AssetError(path, f"not a readable PyTorch checkpoint ({type(exc).__name__}: {exc})") from exc
    try:
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
        except pickle.UnpicklingError as exc:  # a global outside torch's allow-list (OmegaConf hparams, ...)
            if not is_zip:
                why = torch_load_reason(exc)
                raise AssetError(path, f"not a readable PyTorch checkpoint: a legacy (non-zip) file that "
                                       f"torch's weights-only unpickler refuses ({why}); it is never "
                                       "unpickled any other way (re-save it with torch.save from a trusted "
                                       "copy)") from exc  # fmt: skip
            inert: Any = _InertPickleModule
            obj = torch.load(path, map_location="cpu", weights_only=False, pickle_module=inert)
    except AssetError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure means "not a readable checkpoint"
        why = torch_load_reason(exc)
        raise AssetError(path, f"not a readable PyTorch checkpoint ({type(exc).__name__}: {why})") from exc
    state = obj.get("state_dict", obj) if isinstance(obj, dict) else None
    if not isinstance(state, dict):
        raise AssetError(path, "checkpoint holds no state_dict")
    return {str(k): v for k, v in state.items() if isinstance(v, torch.Tensor)}


def submodule_state(state: dict[str, torch.Tensor], name: str, path: Path) -> dict[str, torch.Tensor]:
    """Keys under ``<prefix>.<name>.`` (prefix e.g. ``deca``) with that part stripped."""
    marker = f"{name}.encoder.conv1.weight"
    hits = [k for k in state if k == marker or k.endswith("." + marker)]
    if len(hits) != 1:
        raise AssetError(path, f"expected one '{marker}' key in the state_dict, found {len(hits)}")
    head = hits[0][: -len("encoder.conv1.weight")]
    return {k[len(head) :]: v for k, v in state.items() if k.startswith(head)}


def _regressor(sub: dict[str, torch.Tensor], name: str, path: Path) -> ResnetRegressor:
    try:
        width = int(sub["encoder.conv1.weight"].shape[0])
        hidden = int(sub["layers.0.weight"].shape[0])
        outsize = int(sub["layers.2.weight"].shape[0])
    except KeyError as exc:
        raise AssetError(path, f"{name}: missing key {exc}") from exc
    module = ResnetRegressor(outsize, width, hidden)
    try:
        module.load_state_dict(sub, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if "\n" in str(exc) else str(exc)
        raise AssetError(path, f"{name} does not match EMOCA's ResnetEncoder: {first}") from exc
    return module.eval()


def load_emoca(path: Path, expression_pose: ExpressionPose | None = None) -> EmocaModules:
    """EMOCA-v2 E_c and E_e from a checkpoint, loaded with ``strict=True``.

    expression_pose: E_e's pose variant when its output size (53) is ambiguous; inferred otherwise.
    """
    state = read_state_dict(path)
    coarse = _regressor(submodule_state(state, COARSE_KEY, path), COARSE_KEY, path)
    expression = _regressor(submodule_state(state, EXPRESSION_KEY, path), EXPRESSION_KEY, path)
    n_coarse = coarse.outsize
    if n_coarse != N_COARSE:
        raise AssetError(path, f"{COARSE_KEY} has {n_coarse} outputs, EMOCA's coarse code has {N_COARSE}")
    try:
        pose = infer_expression_pose(expression.outsize, expression_pose)
    except ValueError as exc:
        raise AssetError(path, str(exc)) from exc
    return EmocaModules(coarse, expression, pose)

"""Hostile model files never run code: a canary payload in every format the CLI reads, made here.

Each payload's ``__reduce__`` either runs ``touch CANARY`` through ``os.system`` or creates the canary
with ``builtins.open``. A control test first shows that the payloads are live (plain ``pickle.loads``
and torch's legacy loader do create the canary); every CLI run must then end with one
``hdtf3d: error: <file>: <reason>`` line, its documented exit code, no traceback and no canary.
"""

from __future__ import annotations

import io
import os
import pickle
import shlex
import tarfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.errors import EXIT_ASSET, EXIT_SHARD, EXIT_USAGE, AssetError, HDTF3DError
from hdtf3d.face_model.landmarks import load_deca68_embedding
from hdtf3d.train.emotion import load_templates
from hdtf3d.train.trainer import load_checkpoint

DEMO = Path(__file__).resolve().parents[2] / "hdtf3d" / "assets" / "demo" / "face_model"


class _System:
    """Unpickling it runs ``touch <path>``."""

    def __init__(self, canary: Path) -> None:
        self.canary = canary

    def __reduce__(self) -> tuple[Callable[..., Any], tuple[Any, ...]]:
        return os.system, (f"touch {shlex.quote(str(self.canary))}",)


class _Open:
    """Unpickling it creates ``<path>`` with ``builtins.open``."""

    def __init__(self, canary: Path) -> None:
        self.canary = canary

    def __reduce__(self) -> tuple[Callable[..., Any], tuple[Any, ...]]:
        return open, (str(self.canary), "w")


PAYLOADS = {"system": _System, "open": _Open}


def _legacy_ckpt(path: Path, payload: object) -> None:
    torch.save({"state_dict": {"w": torch.zeros(2)}, "hparams": payload}, path,
               _use_new_zipfile_serialization=False)  # fmt: skip


def _legacy_first_object(path: Path, payload: object) -> None:
    """The payload where torch's legacy format keeps its magic number (the file's first pickle)."""
    buf = io.BytesIO()
    torch.save({"w": torch.zeros(2)}, buf, _use_new_zipfile_serialization=False)
    path.write_bytes(pickle.dumps(payload, protocol=2) + buf.getvalue())


def _legacy_tar(path: Path, payload: object) -> None:
    """PyTorch's oldest (tar) format: its ``pickle`` member holds the payload."""
    with tarfile.open(path, "w", format=tarfile.PAX_FORMAT) as tar:
        for name, data in (("storages", pickle.dumps(0)), ("tensors", pickle.dumps(0)),
                           ("pickle", pickle.dumps(payload, protocol=2))):  # fmt: skip
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))


def _zip_ckpt(path: Path, payload: object) -> None:
    torch.save({"state_dict": {"w": torch.zeros(2)}, "hyper_parameters": payload}, path)


def _plain_pickle(path: Path, payload: object) -> None:
    path.write_bytes(pickle.dumps({"state_dict": payload}, protocol=4))


def _torchscript(path: Path, payload: object) -> None:
    torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(path))


CHECKPOINTS = {"zip": _zip_ckpt, "legacy": _legacy_ckpt, "legacy_first": _legacy_first_object,
               "legacy_tar": _legacy_tar, "plain_pickle": _plain_pickle,
               "torchscript": _torchscript}  # fmt: skip


def _object_npy(payload: object) -> bytes:
    member = io.BytesIO()
    np.lib.format.write_array(member, np.array([payload, 1], dtype=object), allow_pickle=True)
    return member.getvalue()


def _npz(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(f"{name}.npy", data)
    return path


def _model_npz_with_object(path: Path, payload: object) -> Path:
    """The demo face model with an object (pickled) member added."""
    with zipfile.ZipFile(DEMO / "demo_face_model.npz") as src:
        members = {n[:-4]: src.read(n) for n in src.namelist()}
    return _npz(path, {**members, "v_template": _object_npy(payload)})


def _check_cli(args: list[str], canary: Path, code: int = EXIT_ASSET) -> None:
    result = CliRunner().invoke(main, args)
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == code, (result.exit_code, result.output, result.stderr)
    assert not canary.exists(), f"the payload ran: {args}"
    assert "Traceback" not in result.output + result.stderr
    assert any(ln.startswith("hdtf3d: error: ") for ln in lines), result.stderr
    assert result.exception is None or isinstance(result.exception, SystemExit)


@pytest.fixture
def canary(tmp_path: Path) -> Path:
    return tmp_path / "CANARY"


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
def test_the_payloads_are_live(kind: str, canary: Path, tmp_path: Path) -> None:
    """Control: the standard unpickler and torch's legacy loader do run them."""
    pickle.loads(pickle.dumps(PAYLOADS[kind](canary)))
    assert canary.exists()
    canary.unlink()
    _legacy_first_object(tmp_path / "x.ckpt", PAYLOADS[kind](canary))
    with pytest.raises(Exception):  # noqa: B017 - it runs the payload, then fails on the magic number
        torch.load(tmp_path / "x.ckpt", weights_only=False)
    assert canary.exists()


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
@pytest.mark.parametrize("fmt", sorted(CHECKPOINTS))
def test_export_emoca_never_runs_a_checkpoint(fmt: str, kind: str, canary: Path, tmp_path: Path) -> None:
    ckpt = tmp_path / f"evil_{fmt}.ckpt"
    CHECKPOINTS[fmt](ckpt, PAYLOADS[kind](canary))
    _check_cli(["assets", "export-emoca", str(ckpt), "-o", str(tmp_path / "out")], canary)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
@pytest.mark.parametrize("protocol", [0, 2, 5])
def test_install_flame_pickle_is_refused(protocol: int, kind: str, canary: Path, tmp_path: Path) -> None:
    model = tmp_path / "generic_model.pkl"
    model.write_bytes(pickle.dumps({"v_template": PAYLOADS[kind](canary)}, protocol=protocol))
    emb = DEMO / "demo_mediapipe_embedding.npz"
    _check_cli(["assets", "install-flame", str(model), "--embedding", str(emb), "--to", str(tmp_path / "to")],
               canary)  # fmt: skip


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
def test_install_flame_npz_object_members_are_refused(kind: str, canary: Path, tmp_path: Path) -> None:
    model = _model_npz_with_object(tmp_path / "model.npz", PAYLOADS[kind](canary))
    emb = DEMO / "demo_mediapipe_embedding.npz"
    _check_cli(["assets", "install-flame", str(model), "--embedding", str(emb), "--to", str(tmp_path / "a")],
               canary)  # fmt: skip
    with zipfile.ZipFile(emb) as src:
        members = {n[:-4]: src.read(n) for n in src.namelist()}
    bad_emb = _npz(tmp_path / "emb.npz", {**members, "lmk_b_coords": _object_npy(PAYLOADS[kind](canary))})
    _check_cli(["assets", "install-flame", str(DEMO / "demo_face_model.npz"), "--embedding", str(bad_emb),
                "--to", str(tmp_path / "b")], canary)  # fmt: skip


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
@pytest.mark.parametrize("fmt", ["zip", "legacy", "legacy_first", "plain_pickle"])
def test_training_checkpoints_are_never_run(fmt: str, kind: str, canary: Path, tmp_path: Path) -> None:
    ckpt = tmp_path / "last.pt"
    CHECKPOINTS[fmt](ckpt, PAYLOADS[kind](canary))
    with pytest.raises(HDTF3DError):
        load_checkpoint(ckpt)
    shards = tmp_path / "shards"
    shards.mkdir()
    _check_cli(["evaluate", str(ckpt), str(shards)], canary, code=EXIT_SHARD)


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
def test_templates_and_deca_embedding_are_never_run(kind: str, canary: Path, tmp_path: Path) -> None:
    templates = _npz(tmp_path / "templates.npz", {"names": _object_npy(PAYLOADS[kind](canary))})
    with pytest.raises(HDTF3DError, match="pickled data"):
        load_templates(templates)
    audio = tmp_path / "a.wav"
    audio.write_bytes(b"RIFF")
    _check_cli(["animate", str(audio), "--checkpoint", str(audio), "--reference", str(audio),
                "--camera-from", str(audio), "-o", str(tmp_path / "o.parquet"), "--emotion", "angry",
                "--templates", str(templates)], canary, code=EXIT_USAGE)  # fmt: skip
    deca = tmp_path / "landmark_embedding.npy"
    deca.write_bytes(_object_npy(PAYLOADS[kind](canary)))
    with pytest.raises(AssetError, match="forbidden global"):
        load_deca68_embedding(deca)
    assert not canary.exists()

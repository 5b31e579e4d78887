"""``hdtf3d assets install-flame``: validate a user's FLAME model (+ MediaPipe embedding) and install it.

Files are copied into an assets folder (default: the user cache dir, third in the search path) under
``flame/`` and listed in its ``manifest.json`` with their sha256, so every later run resolves and
verifies them like any other asset.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from typing import Any

from hdtf3d.assets.registry import MANIFEST_NAME, read_manifest, sha256_file, user_assets_dir, write_manifest
from hdtf3d.errors import AssetError

FLAME_LICENCE = "FLAME licence: non-commercial scientific research only (https://flame.is.tue.mpg.de)"
FLAME_RELEASES = ("2020", "2023")
FLAME_2023_WARNING = (
    "FLAME 2023 installed, but EMOCA(-v2)'s encoders predict FLAME 2020 coefficients: shape and "
    "expression codes decoded with FLAME 2023 are not the faces the encoders meant. Use FLAME 2020 "
    "(FLAME2020/generic_model.pkl) with EMOCA."
)
_RELEASE_IN_NAME = re.compile(r"flame[ _-]?(20\d\d)", re.IGNORECASE)


def flame_release(model: Path) -> str | None:
    """The FLAME release a model file is, from its name or its folder's (``FLAME2020/generic_model.pkl``,
    ``flame2023.pkl``, ``FLAME2023/flame2023_no_jaw.pkl``); None when neither says.

    The two releases have the same topology and array shapes, so their contents cannot tell them apart.
    """
    for name in (model.name, model.parent.name):
        match = _RELEASE_IN_NAME.search(name)
        if match:
            return match.group(1)
    return None


def install_flame(model: Path, embedding: Path | None = None, to: Path | None = None,
                  release: str | None = None) -> dict[str, Any]:
    """Validate and copy ``model`` (.pkl/.npz) and ``embedding`` (.npz) into ``to``; returns the entries.

    The embedding may be omitted only when ``to`` already holds one (it must index the new model).
    ``release`` ("2020"/"2023") defaults to :func:`flame_release` of the file name. It is recorded in the
    face model's entry (``flame_release``); FLAME 2023 also gets a ``warning`` (EMOCA's codes are FLAME
    2020 ones) that every shard's ``assets`` metadata then carries and ``track`` prints.
    """
    from hdtf3d.face_model.flame import load_face_model
    from hdtf3d.face_model.landmarks import load_mediapipe_embedding

    to = Path(to) if to is not None else user_assets_dir()
    data = load_face_model(model)  # raises AssetError(model, reason) on a bad file
    release = release or flame_release(Path(model))
    if release is not None and release not in FLAME_RELEASES:
        raise AssetError(model, f"unknown FLAME release {release!r} (known: {', '.join(FLAME_RELEASES)})")
    existing = read_manifest(to) if (to / MANIFEST_NAME).is_file() else {}
    if embedding is None:
        if "mediapipe_embedding" not in existing:
            raise AssetError(
                model,
                "a MediaPipe landmark embedding is needed with the model; "
                "fix: add --embedding mediapipe_landmark_embedding.npz",
            )
        embedding_path = to / existing["mediapipe_embedding"]["file"]
    else:
        embedding_path = Path(embedding)
    emb = load_mediapipe_embedding(embedding_path)
    n_faces = int(data.faces.shape[0])
    top = int(emb.face_idx.max()) if emb.face_idx.size else -1
    if top >= n_faces:
        raise AssetError(embedding_path, f"indexes face {top} but the model has {n_faces}")
    (to / "flame").mkdir(parents=True, exist_ok=True)
    fix = f"hdtf3d assets install-flame {Path(model).resolve()} --embedding {embedding_path.resolve()}"
    entries: dict[str, Any] = {}
    for asset_id, source in (("face_model", Path(model)), ("mediapipe_embedding", embedding_path)):
        target = to / "flame" / source.name
        if source.resolve() != target.resolve():
            shutil.copyfile(source, target)
        entries[asset_id] = {
            "file": str(target.relative_to(to)),
            "sha256": sha256_file(target),
            "demo": bool(data.is_demo),
            "licence": FLAME_LICENCE if not data.is_demo else "see the demo face model's metadata",
            "description": f"{data.name} ({data.num_vertices} vertices)"
            if asset_id == "face_model"
            else f"MediaPipe landmark embedding ({emb.face_idx.size} landmarks)",
            "fix": fix,
        }
    if not data.is_demo:
        entries["face_model"]["flame_release"] = release
        if release == "2023":
            entries["face_model"]["warning"] = FLAME_2023_WARNING
    write_manifest(to, entries)
    return entries

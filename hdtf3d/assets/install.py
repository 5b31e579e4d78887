"""``hdtf3d assets install-flame``: validate a user's FLAME model (+ MediaPipe embedding) and install it.

Files are copied into an assets folder (default: the user cache dir, third in the search path) under
``flame/`` and listed in its ``manifest.json`` with their sha256, so every later run resolves and
verifies them like any other asset.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from hdtf3d.assets.registry import MANIFEST_NAME, read_manifest, sha256_file, user_assets_dir, write_manifest
from hdtf3d.errors import AssetError

FLAME_LICENCE = "FLAME licence: non-commercial scientific research only (https://flame.is.tue.mpg.de)"


def install_flame(model: Path, embedding: Path | None = None, to: Path | None = None) -> dict[str, Any]:
    """Validate and copy ``model`` (.pkl/.npz) and ``embedding`` (.npz) into ``to``; returns the entries.

    The embedding may be omitted only when ``to`` already holds one (it must index the new model).
    """
    from hdtf3d.face_model.flame import load_face_model
    from hdtf3d.face_model.landmarks import load_mediapipe_embedding

    to = Path(to) if to is not None else user_assets_dir()
    data = load_face_model(model)  # raises AssetError(model, reason) on a bad file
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
    write_manifest(to, entries)
    return entries

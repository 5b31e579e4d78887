"""Rebuild the bundled demo assets in ``hdtf3d/assets/demo`` and its ``manifest.json``.

* ``mediapipe/``: MediaPipe's tflite models + LICENSE from the wheel (:mod:`.mediapipe_wheel`); the
  committed ``canonical_face_model.obj`` comes from MediaPipe's source repository.
* ``face_model/``: the FLAME-format demo face model and its identity MediaPipe embedding, built on the
  canonical mesh by :func:`hdtf3d.face_model.demo.build_demo_face_model`.
* ``encoders/``: the demo EMOCA-v2 ONNX encoders (:func:`hdtf3d.encoders.demo.build_demo_encoders`);
  not committed (~200 MB), their checksums live in the generated ``encoders/manifest.json``.

Checksums: committed assets carry their sha256 in ``demo/manifest.json`` (rewritten here); the
encoders' entries say ``"sha256_in": "encoders/manifest.json"``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hdtf3d.assets.registry import BUNDLED_DIR, sha256_file, write_manifest

DEMO_NOTE = "DEMO WEIGHTS — NOT MEANINGFUL"
APACHE = "Apache-2.0 (Google MediaPipe; see mediapipe/LICENSE)"
ENCODERS_FIX = "hdtf3d assets build-demo --encoders-only"
#: asset id -> (file, demo, licence, description); the committed part of the bundled manifest
BUNDLED: dict[str, tuple[str, bool, str, str]] = {
    "face_detector_short": ("mediapipe/face_detection_short_range.tflite", False, APACHE,
                            "MediaPipe BlazeFace short-range face detector (mediapipe 0.10.21)"),
    "face_detector_full": ("mediapipe/face_detection_full_range_sparse.tflite", False, APACHE,
                           "MediaPipe BlazeFace full-range (sparse) face detector (mediapipe 0.10.21)"),
    "face_mesh": ("mediapipe/face_landmark.tflite", False, APACHE,
                  "MediaPipe face mesh, 468 landmarks (mediapipe 0.10.21)"),
    "iris": ("mediapipe/iris_landmark.tflite", False, APACHE,
             "MediaPipe iris landmarks, 5 per eye (mediapipe 0.10.21)"),
    "canonical_mesh": ("mediapipe/canonical_face_model.obj", False, APACHE,
                       "MediaPipe canonical face mesh (468 vertices), from the MediaPipe source repository"),
    "face_model": ("face_model/demo_face_model.npz", True, APACHE + " (built from the canonical mesh)",
                   "DEMO face model in FLAME format on the MediaPipe canonical mesh; NOT FLAME"),
    "mediapipe_embedding": ("face_model/demo_mediapipe_embedding.npz", True, APACHE,
                            "identity MediaPipe landmark embedding of the demo face model"),
}  # fmt: skip
ENCODERS: dict[str, tuple[str, str]] = {
    "encoder_coarse": ("encoders/demo_emoca_coarse.onnx", f"{DEMO_NOTE}: EMOCA-v2 E_c"),
    "encoder_expression": ("encoders/demo_emoca_expression.onnx", f"{DEMO_NOTE}: EMOCA-v2 E_e"),
}


def bundled_entries(demo_dir: Path = BUNDLED_DIR) -> dict[str, dict[str, Any]]:
    """Manifest entries of the bundled folder, hashing the committed files that exist."""
    entries: dict[str, dict[str, Any]] = {}
    for asset_id, (file, demo, licence, description) in BUNDLED.items():
        path = demo_dir / file
        entries[asset_id] = {"file": file, "demo": demo, "licence": licence, "description": description,
                             "sha256": sha256_file(path) if path.is_file() else None}  # fmt: skip
    for asset_id, (file, description) in ENCODERS.items():
        entries[asset_id] = {"file": file, "demo": True, "licence": "MIT (hdtf3d; seeded random weights)",
                             "description": description, "sha256_in": "encoders/manifest.json",
                             "fix": ENCODERS_FIX}  # fmt: skip
    return entries


def build_demo(
    demo_dir: Path = BUNDLED_DIR, encoders_only: bool = False, wheel: Path | None = None
) -> list[Path]:
    """Rebuild the demo assets (all, or only the encoders) and rewrite ``manifest.json``."""
    from hdtf3d.encoders.demo import build_demo_encoders

    written: list[Path] = []
    if not encoders_only:
        from hdtf3d.assets.mediapipe_wheel import fetch_mediapipe_models
        from hdtf3d.face_model.demo import build_demo_face_model

        written += fetch_mediapipe_models(demo_dir / "mediapipe", wheel)
        canonical = demo_dir / "mediapipe" / "canonical_face_model.obj"
        written += build_demo_face_model(canonical, demo_dir / "face_model")
    written += build_demo_encoders(demo_dir / "encoders")
    written.append(write_manifest(demo_dir, bundled_entries(demo_dir)))
    return written

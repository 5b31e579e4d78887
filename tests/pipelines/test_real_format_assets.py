"""A user who installs FLAME-format assets gets the same pipeline with no code change.

The fixture is FLAME-shaped (5023 vertices, 9976 faces, 300+100 blendshapes, a 105-point MediaPipe
embedding like FLAME's `mediapipe_landmark_embedding.npz`), built from the demo mesh so the fit is
meaningful; it is installed with `hdtf3d assets install-flame` and used through `--assets`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.assets.registry import resolve_assets
from hdtf3d.cli import main
from hdtf3d.face_model.flame import load_face_model, save_face_model_npz
from hdtf3d.face_model.landmarks import LandmarkEmbedding, load_mediapipe_embedding, save_mediapipe_embedding
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_dir

FLAME_V, FLAME_F, K = 5023, 9976, 105


def _flame_shaped(tmp: Path) -> tuple[Path, Path]:
    demo = load_face_model(resolve_assets().path("face_model"))
    demo_emb = load_mediapipe_embedding(resolve_assets().path("mediapipe_embedding"))
    v0, f0 = demo.v_template.shape[0], demo.faces.shape[0]
    extra = FLAME_V - v0

    def pad_v(a: np.ndarray, axis: int) -> np.ndarray:  # extra vertices: copies of vertex 0 (a tiny shell)
        reps = np.take(a, np.zeros(extra, int), axis=axis)
        return np.concatenate([a, reps], axis=axis)

    faces = np.concatenate([demo.faces, np.tile(demo.faces[:1], (FLAME_F - f0, 1))])
    data = dataclasses.replace(
        demo, v_template=pad_v(demo.v_template, 0), faces=faces, shapedirs=pad_v(demo.shapedirs, 0),
        exprdirs=pad_v(demo.exprdirs, 0), posedirs=np.zeros((36, FLAME_V * 3)),
        j_regressor=np.concatenate([demo.j_regressor, np.zeros((5, extra))], axis=1),
        lbs_weights=pad_v(demo.lbs_weights, 0), name="flame-shaped-fixture", is_demo=False,
    )  # fmt: skip
    ids = np.sort(np.random.default_rng(0).choice(468, K, replace=False))  # FLAME embeds 105 mesh ids
    emb = LandmarkEmbedding(face_idx=demo_emb.face_idx[ids], bary=demo_emb.bary[ids], landmark_ids=ids)
    model, emb_path = tmp / "generic_model.npz", tmp / "mediapipe_landmark_embedding.npz"
    save_face_model_npz(data, model, meta={"name": "flame-shaped-fixture", "is_demo": False})
    save_mediapipe_embedding(emb, emb_path)
    return model, emb_path


@pytest.mark.slow
def test_installed_flame_format_assets_track_without_code_change(tmp_path: Path) -> None:
    from tests.conftest import DEMO_CLIP

    model, emb = _flame_shaped(tmp_path)
    assets_dir = tmp_path / "assets"
    runner = CliRunner()
    res = runner.invoke(main, ["assets", "install-flame", str(model), "--embedding", str(emb),
                               "--to", str(assets_dir)])  # fmt: skip
    assert res.exit_code == 0, res.output
    installed = resolve_assets(assets_dir)
    assert load_face_model(installed.path("face_model")).v_template.shape == (FLAME_V, 3)
    assert not installed.describe()["face_model"]["demo"]
    out = tmp_path / "shards"
    res = runner.invoke(main, ["track", str(DEMO_CLIP), "-o", str(out), "--end", "1", "--assets",
                               str(assets_dir), "--encoders", "on", "--json"])  # fmt: skip
    assert res.exit_code == 0, res.output
    payload = json.loads(res.stdout[res.stdout.index("{") :])
    assert validate_dir(out).ok
    md = read_shard(out / "frames" / f"{DEMO_CLIP.stem}.parquet").metadata
    assert md["assets"]["face_model"]["demo"] is False  # the installed model was used...
    assert md["assets"]["encoder_coarse"]["demo"] is True  # ...with the bundled demo encoders
    assert payload["residual_median_px"] < 10.0  # 105 landmarks through the FLAME-style embedding


def test_flame_2023_is_installed_with_a_recorded_warning(tmp_path: Path) -> None:
    model, emb = _flame_shaped(tmp_path)
    release_dir = tmp_path / "FLAME2023"
    release_dir.mkdir()
    model_2023 = model.rename(release_dir / "flame2023.npz")
    assets_dir = tmp_path / "assets"
    res = CliRunner().invoke(main, ["assets", "install-flame", str(model_2023), "--embedding", str(emb),
                                    "--to", str(assets_dir)])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "FLAME 2020" in res.stderr and res.stderr.startswith(f"{model_2023}: warning:")
    described = resolve_assets(assets_dir).describe()["face_model"]
    assert "EMOCA" in described["warning"]  # what every shard's metadata["assets"] then records
    entry = json.loads((assets_dir / "manifest.json").read_text())["assets"]["face_model"]
    assert entry["flame_release"] == "2023"
    res = CliRunner().invoke(main, ["assets", "install-flame", str(model_2023), "--embedding", str(emb),
                                    "--to", str(assets_dir), "--flame-release", "2020"])  # fmt: skip
    assert res.exit_code == 0 and "warning" not in res.stderr
    assert "warning" not in resolve_assets(assets_dir).describe()["face_model"]

"""A folder made by `hdtf3d dataset` opens as it is in polars, pyarrow, pandas, DuckDB and HF `datasets`
(landmarks (N, 478, 2), the manifest's splits), and every snippet of docs/format.md "Reading the
dataset" runs.

The folder: two 1-second HDTF intervals of the committed demo clip (with audio), train/test by a split
file, tracked by the real pipeline with the demo assets (~50 frames). The readers that are not
dependencies of hdtf3d come from the test extra (``pip install -e '.[test]'``).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

REPO = Path(__file__).resolve().parents[1]
DEMO_CLIP = REPO / "demo" / "hdtf_RD_Radio34_000.mp4"
SPLITS = {"RD_Radio34_0": "train", "RD_Radio34_1": "test"}


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from hdtf3d.cli import main

    root = tmp_path_factory.mktemp("reading")
    ann = root / "HDTF_dataset"
    ann.mkdir()
    (ann / "RD_annotion_time.txt").write_text("Radio34.mp4 00:00-00:01 00:04-00:05\n")
    videos = root / "videos"
    videos.mkdir()
    (videos / "RD_Radio34.mp4").symlink_to(DEMO_CLIP)
    split = root / "split.json"
    split.write_text(json.dumps({"train": ["RD_Radio34_0"], "test": ["RD_Radio34_1"]}))
    out = root / "shards"
    args = ["dataset", str(videos), "-o", str(out), "--hdtf-annotations", str(ann)]
    result = CliRunner().invoke(main, [*args, "--split-file", str(split), "--json"])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture
def hf_offline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """HF `datasets` on a local folder: no network, its Arrow cache in tmp."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "hf_cache"))


def test_every_reader_opens_the_folder_by_its_path(dataset_dir: Path, hf_offline: None) -> None:
    import duckdb
    import pandas as pd
    import polars as pl
    import pyarrow.parquet as pq

    frames = dataset_dir / "frames"
    n = pq.read_metadata(frames / "RD_Radio34_0.parquet").num_rows * 2  # two 1 s clips, same fps
    lm_pl = pl.read_parquet(frames)["landmarks_px"]
    assert lm_pl.dtype == pl.Array(pl.Float32, (478, 2)) and lm_pl.to_numpy().shape == (n, 478, 2)
    table = pq.read_table(frames)
    assert table.num_rows == n and table.schema.field("landmarks_px").metadata[b"unit"] == b"px"
    df = pd.read_parquet(frames)
    assert np.stack(df["landmarks_px"].map(np.stack)).shape == (n, 478, 2)
    rel = duckdb.sql(f"SELECT landmarks_px FROM '{frames}/*.parquet'")
    assert str(rel.types[0]) == "FLOAT[2][478]" or str(rel.types[0]).startswith("FLOAT[")
    assert np.asarray([r[0] for r in rel.fetchall()], np.float32).shape == (n, 478, 2)

    from datasets import load_dataset

    ds = load_dataset(str(dataset_dir))
    assert sorted(ds) == ["test", "train"]
    for split, clip_id in (("train", "RD_Radio34_0"), ("test", "RD_Radio34_1")):
        part = ds[split].with_format("numpy")
        assert set(part["clip_id"][:]) == {clip_id}
        assert part["landmarks_px"][:].shape == (n // 2, 478, 2)
    manifest = json.loads((dataset_dir / "_manifest.json").read_text())
    assert {c: e["split"] for c, e in manifest["clips"].items()} == SPLITS
    entry = manifest["clips"]["RD_Radio34_0"]
    assert entry["demo_assets"] is True and entry["wav"] == "audio/RD_Radio34_0.wav"
    assert entry["source"]["sha256"] and entry["track"]["face_ratio"] > 0.5


def _snippets() -> list[str]:
    page = (REPO / "docs" / "format.md").read_text(encoding="utf-8")
    section = page.split("## Reading the dataset", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, re.S)


def test_reading_snippets_run(dataset_dir: Path, hf_offline: None, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = _snippets()
    assert len(blocks) >= 5 and any("from hdtf3d import read_shard" in b for b in blocks)
    monkeypatch.chdir(dataset_dir.parent)  # the snippets name the folder "shards"
    for block in blocks:
        namespace: dict = {}
        exec(compile(block, "docs/format.md", "exec"), namespace)  # noqa: S102 - the docs' own code
        assert namespace["lm"].shape[1:] == (478, 2), block


def test_read_shard_import_is_light() -> None:
    code = (
        "import sys\nfrom hdtf3d import read_shard\n"
        "heavy = [m for m in ('torch', 'cv2', 'onnxruntime', 'matplotlib') if m in sys.modules]\n"
        "assert callable(read_shard) and not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, env={**os.environ})
    result = subprocess.run([sys.executable, "-m", "hdtf3d", "--version"], capture_output=True, text=True)
    assert result.returncode == 0 and "hdtf3d" in result.stdout

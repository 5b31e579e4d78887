"""Publishing writes the manifest and the dataset card once per published clip (issue 22).

``publish_clip`` checks the staged clip with its manifest entry held in memory and hands that entry to
its caller: ``hdtf3d track`` writes ``_manifest.json`` and ``README.md`` once per clip, a ``dataset``
worker writes neither (its parent records the entries: one manifest write at the start and one at the
end of a run, one card). Counted by wrapping the one writer both files go through.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from click.testing import CliRunner

import hdtf3d.shards.card as card_mod
import hdtf3d.shards.manifest as manifest_mod
from hdtf3d.cli import main
from hdtf3d.errors import ShardError
from hdtf3d.shards.manifest import load_manifest
from hdtf3d.shards.publish import publish_clip
from hdtf3d.shards.validate import validate_dir
from tests.video_files import cut_packets, decoded_frames, encode_rgb_frames

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "demo" / "hdtf_RD_Radio34_000.mp4"


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``spk_000.mp4`` (1 frame, video only) and ``spk_001.mp4`` (0.2 s of the demo clip, with audio)."""
    folder = tmp_path_factory.mktemp("videos")
    encode_rgb_frames(folder / "spk_000.mp4", decoded_frames(DEMO, 0, 1))
    cut_packets(DEMO, folder / "spk_001.mp4", 0.2)
    return folder


@pytest.fixture
def writes(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """Every path written through the manifest's and the card's atomic writer, in order."""
    seen: list[Path] = []

    def counting(path: Path, data: bytes) -> None:
        seen.append(Path(path))
        original(path, data)

    original = manifest_mod.atomic_write_bytes
    monkeypatch.setattr(manifest_mod, "atomic_write_bytes", counting)
    monkeypatch.setattr(card_mod, "atomic_write_bytes", counting)
    return seen


def _names(seen: list[Path], out: Path) -> list[str]:
    return [str(p.relative_to(out)) if p.is_relative_to(out) else str(p) for p in seen]


def test_track_writes_manifest_and_card_once_per_published_clip(videos: Path, tmp_path: Path,
                                                                writes: list[Path]) -> None:
    out = tmp_path / "out"
    for n, clip in enumerate(("spk_000", "spk_001"), start=1):
        res = CliRunner().invoke(main, ["track", str(videos / f"{clip}.mp4"), "-o", str(out),
                                        "--no-progress", "--split", "train"])  # fmt: skip
        assert res.exit_code == 0, res.output
        assert _names(writes, out) == ["_manifest.json", "README.md"] * n  # nothing in staging
    report = validate_dir(out)
    assert report.ok, report.problems
    clips = load_manifest(out)["clips"]
    assert sorted(clips) == ["spk_000", "spk_001"] and {e["split"] for e in clips.values()} == {"train"}
    assert clips["spk_000"]["wav"] is None and clips["spk_001"]["wav"] == "audio/spk_001.wav"


def test_dataset_workers_write_no_manifest_or_card(videos: Path, tmp_path: Path, writes: list[Path]) -> None:
    from hdtf3d.assets.registry import resolve_assets
    from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset
    from pipelines.track import TrackConfig

    out = tmp_path / "out"
    plan = plan_dataset([videos])
    opts = RunOptions(workers=1, backend="inline", progress=False)  # the real tracker, in this process
    summary = run_dataset(plan, choose_split(plan, None, None, 0, out), out, TrackConfig(encoders=False),
                          resolve_assets(), opts)  # fmt: skip
    assert summary["clips"]["ok"] == 2, summary
    # the parent's consolidation at the start (the split) and at the end (both entries), one card
    assert _names(writes, out) == ["_manifest.json", "_manifest.json", "README.md"]
    assert validate_dir(out).ok
    entry = load_manifest(out)["clips"]["spk_001"]
    assert entry["parquet_bytes"] == (out / "frames" / "spk_001.parquet").stat().st_size
    assert entry["wav_bytes"] == (out / "audio" / "spk_001.wav").stat().st_size


def test_an_entry_strict_json_cannot_hold_is_not_published(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                            ) -> None:  # fmt: skip
    """The entry is checked as the manifest will hold it: a value strict JSON refuses (here a made-up
    NaN residual) stops the clip before its files move, so no published clip lacks its manifest entry."""
    import numpy as np

    import hdtf3d.shards.publish as publish_mod
    from hdtf3d.shards.schema import load_schema
    from hdtf3d.shards.writer import ShardWriter

    real = publish_mod.manifest_entry
    monkeypatch.setattr(publish_mod, "manifest_entry", lambda *a: {**real(*a), "duration_s": math.nan})
    meta = {"hdtf3d_version": "test", "clip_id": "c", "source": {"path": "c.mp4"}, "fps": 25.0, "width": 64,
            "height": 48, "assets": {}, "demo_assets": True, "config_hash": "h", "identity": {},
            "audio": {"present": False, "file": None, "sample_rate": None}}  # fmt: skip

    def write(path: Path) -> None:  # 3 frames without a face (NaN parameters): a valid shard
        cols: dict[str, object] = {}
        for col in (c for c in load_schema().columns if not c.optional):
            dtype = "U1" if col.name == "clip_id" else col.dtype
            cols[col.name] = np.full((3, *col.shape), "c" if dtype == "U1" else 0, dtype=dtype)
            if col.dtype.startswith("float"):
                cols[col.name] = np.full((3, *col.shape), np.nan, dtype=col.dtype)
        cols["frame_index"], cols["timestamp_s"] = np.arange(3, dtype=np.int32), np.arange(3) / 25.0
        cols["image_size"] = np.tile(np.array([64, 48], dtype=np.int32), (3, 1))
        with ShardWriter(path, meta) as writer:
            writer.write_batch(cols)

    with pytest.raises(ShardError, match="not strict JSON"):
        publish_clip(tmp_path / "out", "c", None, write, after=lambda *_: pytest.fail("published"))
    assert not (tmp_path / "out").exists()

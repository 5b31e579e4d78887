"""`hdtf3d export` on a real tracked clip (2 s of the committed HDTF demo clip): round trip against the
face model posed from the shard, frame and wav counts at 25/30/60 fps, the split at unusable frames,
and the numpy snippets of docs/export.md run as written."""

from __future__ import annotations

import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from hdtf3d.assets.registry import resolve_assets
from hdtf3d.face_model.loaded import load_face_assets
from hdtf3d.shards.reader import read_shard

sys.path.insert(0, str(Path(__file__).parent))
from tests.video_files import cut_packets  # noqa: E402  (the packet-copy clip cutter)

DOCS = Path(__file__).resolve().parents[2] / "docs" / "export.md"


def _cli(args: list[str]) -> tuple[int, dict]:
    from hdtf3d.cli import main

    res = CliRunner().invoke(main, [*args, "--json"])
    start = res.stdout.find("{")
    return res.exit_code, (json.loads(res.stdout[start:]) if start >= 0 else {"output": res.output})


@pytest.fixture(scope="module")
def tracked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset folder with one real tracked clip of 50 frames (25 fps) and its wav."""
    demo_clip = Path(__file__).resolve().parents[2] / "demo" / "hdtf_RD_Radio34_000.mp4"
    root = tmp_path_factory.mktemp("export")
    (root / "raw").mkdir()
    cut_packets(demo_clip, root / "raw" / "RD_Radio34.mp4", 2.0)
    code, summary = _cli(["dataset", str(root / "raw"), "-o", str(root / "shards")])
    assert code == 0, summary
    return root / "shards"


def _posed_from_shard(shard_path: Path) -> np.ndarray:
    """(N, V, 3): the face model posed straight from the shard's columns (head pose excluded)."""
    shard = read_shard(shard_path)
    assets = resolve_assets()
    face = load_face_assets(assets.path("face_model"), assets.path("mediapipe_embedding"))
    shape = np.asarray(shard.metadata["identity"]["shape"], np.float64)
    model = face.model(shape.size, shard.array("expression").shape[1])
    col = {k: np.nan_to_num(shard.array(k).astype(np.float64))
           for k in ("expression", "pose_jaw", "pose_neck", "pose_eye_left", "pose_eye_right")}  # fmt: skip
    return model.forward(shape=np.tile(shape, (shard.num_frames, 1)), **col).vertices


def _wav_samples(path: Path) -> int:
    import wave

    with wave.open(str(path)) as w:
        assert w.getframerate() == 16000 and w.getnchannels() == 1
        return w.getnframes()


def _check_vertices(tracked: Path, clip: str, src_fps: int, frames: int, out_root: Path) -> None:
    """Export at 25/30/60 fps: frame and wav counts, and the output frames that fall on a source frame
    (every fps/gcd-th, from source frame src_fps/gcd-th) equal the face model posed from the shard."""
    posed = _posed_from_shard(tracked / "frames" / f"{clip}.parquet")
    assert posed.shape[0] == frames
    subject = clip.replace("_", "-")  # FaceFormer-style loaders: subject = name without its last _ field
    duration = frames / src_fps
    for fps in (25, 30, 60):
        out = out_root / f"v{fps}"
        code, summary = _cli(["export", str(tracked), "--format", "vertices", "--fps", str(fps),
                              "-o", str(out)])  # fmt: skip
        assert code == 0, summary
        (seq,) = summary["sequences"]
        assert seq["sequence"] == f"{subject}_01" and seq["rows"] == [0, frames] and seq["split"] == "train"
        verts = np.load(out / "vertices_npy" / f"{subject}_01.npy")
        assert verts.dtype == np.float32 and verts.shape[1] == posed.shape[1] * 3
        assert abs(len(verts) - duration * fps) <= 1
        assert _wav_samples(out / "wav" / f"{subject}_01.wav") == round(len(verts) / fps * 16000)
        step_out, step_src = fps // np.gcd(src_fps, fps), src_fps // np.gcd(src_fps, fps)
        got = verts[::step_out].reshape(-1, posed.shape[1], 3)
        want = posed[::step_src][: len(got)]
        assert len(got) >= 2
        np.testing.assert_allclose(got, want, atol=1e-6)  # 1 µm: float32 storage of metre coordinates


def test_vertices_round_trip_and_counts(tracked: Path, tmp_path: Path) -> None:
    _check_vertices(tracked, "RD_Radio34", 25, 50, tmp_path)
    posed = _posed_from_shard(tracked / "frames" / "RD_Radio34.parquet")
    with open(tmp_path / "v25" / "templates.pkl", "rb") as fh:
        import pickle

        templates = pickle.load(fh)
    assert list(templates) == ["RD-Radio34"] and templates["RD-Radio34"].shape == posed.shape[1:]
    (seq,) = [p.stem for p in (tmp_path / "v25" / "wav").glob("*.wav")]  # the loaders' subject rules:
    assert "_".join(seq.split("_")[:-1]) == seq.split("_")[0] == "RD-Radio34" and int(seq[-2:]) == 1
    assert (tmp_path / "v25" / "subjects_train.txt").read_text() == "RD-Radio34\n"


def test_flame_npz_poses_like_the_vertices(tracked: Path, tmp_path: Path) -> None:
    code, summary = _cli(["export", str(tracked), "--format", "flame-npz", "--fps", "30", "-o",
                          str(tmp_path / "f")])  # fmt: skip
    assert code == 0, summary
    code, _ = _cli(["export", str(tracked), "--format", "vertices", "--fps", "30", "-o", str(tmp_path / "v")])
    f = np.load(tmp_path / "f" / "flame" / "RD-Radio34_01.npz")
    n = len(f["times_s"])
    assert abs(n - 2.0 * 30) <= 1 and float(f["fps"]) == 30.0
    for key in ("expression", "jaw_pose", "global_pose", "neck_pose", "eye_pose", "pose", "cam_translation",
                "focal_px", "principal_point_px", "face_found", "fit_ok", "interpolated", "low_confidence"):
        assert len(f[key]) == n, key
    np.testing.assert_array_equal(f["pose"], np.concatenate([f["global_pose"], f["jaw_pose"]], 1))
    assert np.all(np.diff(f["times_s"]) == pytest.approx(1 / 30))
    assets = resolve_assets()
    model = load_face_assets(assets.path("face_model"), assets.path("mediapipe_embedding")).model(
        f["shape"].size, f["expression"].shape[1])
    verts = model.forward(shape=np.tile(f["shape"], (n, 1)), expression=f["expression"],
                          pose_jaw=f["jaw_pose"], pose_neck=f["neck_pose"],
                          pose_eye_left=f["eye_pose"][:, :3],
                          pose_eye_right=f["eye_pose"][:, 3:]).vertices  # fmt: skip
    exported = np.load(tmp_path / "v" / "vertices_npy" / "RD-Radio34_01.npy").reshape(n, -1, 3)
    np.testing.assert_allclose(verts, exported, atol=1e-5)  # float32 parameters re-posed


def _with_gap(tracked: Path, dst: Path, rows: slice) -> Path:
    """A copy of the dataset folder whose shard has no usable fit on ``rows``."""
    shutil.copytree(tracked, dst)
    path = dst / "frames" / "RD_Radio34.parquet"
    table = pq.read_table(path)
    expr = np.stack(table.column("expression").to_numpy(zero_copy_only=False)).astype(np.float32)
    expr[rows] = np.nan
    field = table.schema.field("expression")
    column = pa.FixedSizeListArray.from_arrays(pa.array(expr.reshape(-1), pa.float32()), expr.shape[1])
    meta = {k: v for k, v in pq.ParquetFile(path).metadata.metadata.items() if k != b"ARROW:schema"}
    table = table.set_column(table.schema.get_field_index("expression"), field, column.cast(field.type))
    pq.write_table(table.replace_schema_metadata(meta), path)
    return dst


def test_split_at_unusable_frames(tracked: Path, tmp_path: Path) -> None:
    data = _with_gap(tracked, tmp_path / "gap", slice(20, 24))
    code, summary = _cli(["export", str(data), "--format", "flame-npz", "--fps", "25", "--min-seconds", "0.5",
                          "-o", str(tmp_path / "out")])  # fmt: skip
    assert code == 0, summary
    assert [(s["sequence"], s["rows"], s["frames"]) for s in summary["sequences"]] == [
        ("RD-Radio34_01", [0, 20], 20), ("RD-Radio34_02", [24, 50], 26)]
    second = summary["sequences"][1]
    assert second["start_s"] == pytest.approx(24 / 25)
    assert _wav_samples(tmp_path / "out" / "wav" / "RD-Radio34_02.wav") == 26 * 640
    code, summary = _cli(["export", str(data), "--format", "flame-npz", "--min-seconds", "0.9",
                          "-o", str(tmp_path / "out2")])  # fmt: skip
    assert [s["sequence"] for s in summary["sequences"]] == ["RD-Radio34_01"]
    assert summary["dropped_short_parts"] == [{"clip_id": "RD_Radio34", "rows": [0, 20], "duration_s": 0.8}]


def _doc_snippet(tag: str) -> str:
    text = DOCS.read_text(encoding="utf-8")
    m = re.search(rf"<!-- run-by-test: {re.escape(tag)} -->\s*```python\n(.*?)```", text, re.S)
    assert m, f"no snippet '{tag}' in {DOCS}"
    return m.group(1)


@pytest.mark.parametrize("layout", ["vertices", "flame-npz"])
def test_docs_snippets_load_the_layouts(tracked: Path, tmp_path: Path, layout: str) -> None:
    out = tmp_path / layout
    code, summary = _cli(["export", str(tracked), "--format", layout, "--fps", "60", "-o", str(out)])
    assert code == 0, summary
    scope: dict = {"OUT": str(out)}
    exec(compile(_doc_snippet(layout), str(DOCS), "exec"), scope)  # the README/docs text, as written
    if layout == "vertices":
        assert scope["verts"].shape == (120, scope["template"].size) and scope["motion"].ndim == 3
    else:
        assert scope["coef"]["exp"].shape[0] == 120 and scope["measured"].dtype == bool


def test_real_30fps_clip(tmp_path: Path) -> None:
    """A 30 fps h264 + 44.1 kHz AAC real clip (shared test media): 30 -> 25 / 60 fps."""
    src = Path(__file__).resolve().parents[3] / "shared" / "media" / "vrt_face4.mp4"
    if not src.is_file():
        pytest.skip(f"{src} absent (shared test media)")
    (tmp_path / "raw").mkdir()
    cut_packets(src, tmp_path / "raw" / "vrt.mp4", 1.0)
    code, summary = _cli(["dataset", str(tmp_path / "raw"), "-o", str(tmp_path / "shards")])
    assert code == 0, summary
    _check_vertices(tmp_path / "shards", "vrt", 30, 30, tmp_path)


def test_export_is_byte_identical_on_rerun(tracked: Path, tmp_path: Path) -> None:
    for layout in ("vertices", "flame-npz"):
        runs = []
        for k in range(2):
            out = tmp_path / f"{layout}-{k}"
            assert _cli(["export", str(tracked), "--format", layout, "--fps", "30", "-o", str(out)])[0] == 0
            files = sorted(p for p in out.rglob("*") if p.is_file())
            runs.append({p.relative_to(out).as_posix(): p.read_bytes() for p in files})
        assert runs[0] == runs[1] and len(runs[0]) >= 3


def test_clips_with_the_same_subject_name(tracked: Path, tmp_path: Path) -> None:
    """RD_Radio34 and RD-Radio34 both map to subject RD-Radio34: the second one is not exported."""
    data = tmp_path / "two"
    shutil.copytree(tracked, data)
    src = data / "frames" / "RD_Radio34.parquet"
    kv = dict(pq.ParquetFile(src).metadata.metadata)
    meta = json.loads(kv[b"hdtf3d"])
    meta["clip_id"] = "RD-Radio34"
    kv[b"hdtf3d"] = json.dumps(meta).encode()
    kv.pop(b"ARROW:schema", None)
    table = pq.read_table(src)
    pq.write_table(table.replace_schema_metadata(kv), data / "frames" / "RD-Radio34.parquet")
    shutil.copy(data / "audio" / "RD_Radio34.wav", data / "audio" / "RD-Radio34.wav")
    code, summary = _cli(["export", str(data), "--format", "flame-npz", "-o", str(tmp_path / "out")])
    assert code == 1
    assert [s["clip_id"] for s in summary["sequences"]] == ["RD-Radio34"]  # sorted first
    (failed,) = summary["failed"]
    assert failed["clip_id"] == "RD_Radio34" and "taken by clip RD-Radio34" in failed["error"]

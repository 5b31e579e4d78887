"""A valid directory passes; each kind of damage is found with its file, column, frame and reason."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from click.testing import CliRunner

from hdtf3d.cli.validate import validate
from hdtf3d.shards.manifest import MANIFEST_NAME, dump_manifest, load_manifest, sha256_file
from hdtf3d.shards.validate import validate_dir, validate_shard

A = "clip_a.parquet"
F: Any = None  # the conftest Factory (set by the autouse fixture below)
V = 2  # layout version of this test's shard_dir (set by the autouse fixture below)


@pytest.fixture(autouse=True)
def _factory(factory: Any, layout_version: int) -> None:
    global F, V
    F, V = factory, layout_version


def rel(name: str) -> str:
    """A clip file's name as validate reports it: relative to the folder (``frames/a.parquet`` in v2)."""
    if V == 2 and name.endswith(".parquet"):
        return f"frames/{name}"
    if V == 2 and name.endswith(".wav"):
        return f"audio/{name}"
    return name


def at(directory: Path, name: str) -> Path:
    """The path of a clip file (``clip_a.parquet``, ``clip_a.wav``) in this test's layout."""
    return directory / rel(name)


def problems_of(directory: Path) -> list[tuple[str, str | None, int | None, str]]:
    return [(p.file, p.column, p.frame, p.reason) for p in validate_dir(directory).problems]


def has(problems: list, file: str, column: str | None, reason: str, frame: int | None = None) -> bool:
    return any(
        f == rel(file) and c == column and reason in r and (frame is None or fr == frame)
        for f, c, fr, r in problems
    )


def edit_manifest(directory: Path, edit: Callable[[dict], None]) -> None:
    doc = load_manifest(directory)
    edit(doc)
    (directory / MANIFEST_NAME).write_bytes(dump_manifest(doc))


def resync(directory: Path, clip: str = "clip_a") -> None:
    """Refresh the manifest checksum/rows after an edit, so only the edit's own problem remains."""

    def fix(doc: dict) -> None:
        doc["clips"][clip]["parquet_sha256"] = sha256_file(at(directory, f"{clip}.parquet"))

    edit_manifest(directory, fix)


def test_valid_directory_passes(shard_dir: Path) -> None:
    report = validate_dir(shard_dir)
    assert report.ok, [str(p) for p in report.problems]
    assert (report.clips, report.frames) == (2, 70)
    assert validate_shard(at(shard_dir, A)) == []
    runner = CliRunner()
    result = runner.invoke(validate, [str(shard_dir)])
    assert result.exit_code == 0, result.output
    assert result.output.strip().endswith("OK, 2 clips, 70 frames")
    result = runner.invoke(validate, [str(shard_dir), "--json"])
    assert result.exit_code == 0
    doc = json.loads(result.output)
    assert doc["ok"] is True and doc["problems"] == [] and doc["frames"] == 70


def test_cli_exit_codes_and_help(shard_dir: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    help_text = runner.invoke(validate, ["--help"]).output
    assert "Exit codes: 0 valid; 1 problems found; 2 usage or I/O error" in help_text
    assert runner.invoke(validate, [str(tmp_path / "nope")]).exit_code == 2
    (at(shard_dir, "clip_b.wav")).write_bytes(b"junk")
    result = runner.invoke(validate, [str(shard_dir)])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert lines[0].startswith(f"{rel('clip_b.wav')}: ")
    assert "problems in" in lines[-1]
    doc = json.loads(runner.invoke(validate, [str(shard_dir), "--json"]).output)
    assert doc["ok"] is False and {"file", "column", "frame", "reason"} <= set(doc["problems"][0])


def test_truncated_parquet(shard_dir: Path) -> None:
    data = (at(shard_dir, A)).read_bytes()
    (at(shard_dir, A)).write_bytes(data[: len(data) // 2])
    found = problems_of(shard_dir)
    assert has(found, A, None, "unreadable Parquet (truncated or corrupt)")
    assert has(found, A, None, "parquet sha256 does not match the manifest")


def test_flipped_bytes_in_data_page(shard_dir: Path) -> None:
    path = at(shard_dir, A)
    data = bytearray(path.read_bytes())
    for offset in range(200, 260):  # inside the first data pages, far from the footer
        data[offset] ^= 0xFF
    path.write_bytes(bytes(data))
    found = problems_of(shard_dir)
    assert has(found, A, None, "parquet sha256 does not match the manifest")
    assert any(f == rel(A) and "unreadable" in r for f, _, _, r in found), found


def test_dropped_row(shard_dir: Path) -> None:
    F.rewrite_table(at(shard_dir, A), lambda t: pa.concat_tables([t.slice(0, 10), t.slice(11)]))
    resync(shard_dir)
    found = problems_of(shard_dir)
    assert has(found, A, "frame_index", "gap: frame_index missing", frame=10)
    assert has(found, A, None, "rows 39 != manifest rows 40")
    assert has(found, A, "metadata.num_frames", "num_frames 40 != 39 rows")


def test_duplicated_frame(shard_dir: Path) -> None:
    F.rewrite_table(at(shard_dir, A), lambda t: pa.concat_tables([t.slice(0, 11), t.slice(10)]))
    resync(shard_dir)
    found = problems_of(shard_dir)
    assert has(found, A, "frame_index", "duplicate frame_index 10", frame=11)
    assert has(found, A, "timestamp_s", "timestamp not strictly increasing", frame=11)


def test_non_monotonic_timestamps(shard_dir: Path) -> None:
    def swap(t: pa.Table) -> pa.Table:
        ts = t.column("timestamp_s").to_numpy().copy()
        ts[[20, 21]] = ts[[21, 20]]
        return F.replace_column(t, "timestamp_s", ts)

    F.rewrite_table(at(shard_dir, A), swap)
    resync(shard_dir)
    assert has(problems_of(shard_dir), A, "timestamp_s", "timestamp not strictly increasing", frame=21)


def _edit_values(directory: Path, name: str, frame: int, value: object, clip: str = "clip_a") -> None:
    def edit(t: pa.Table) -> pa.Table:
        values = F.flat_values(t, name)
        values[frame] = value
        return F.replace_column(t, name, values)

    F.rewrite_table(at(directory, f"{clip}.parquet"), edit)
    resync(directory, clip)


@pytest.mark.parametrize(
    ("column", "frame", "value", "reason"),
    [
        ("expression", 12, np.nan, "NaN where face_found"),
        ("pose_jaw", 5, np.nan, "NaN where interpolated"),
        ("cam_rotation", 3, np.inf, "infinite value"),
        ("pose_jaw", 9, 4.0, "rotation |r| > pi"),
        ("focal_px", 14, -1.0, "focal length not positive"),
        ("landmarks_px", 15, 2000.0, "landmarks more than 50% of the image outside it"),
        ("det_score", 16, 1.5, "value outside [0, 1]"),
        ("landmark_confidence", 17, -0.1, "value outside [0, 1]"),
        ("cam_translation", 18, -0.5, "translation z (depth) not positive"),
    ],
)
def test_bad_values(shard_dir: Path, column: str, frame: int, value: float, reason: str) -> None:
    _edit_values(shard_dir, column, frame, value)
    found = problems_of(shard_dir)
    assert has(found, A, column, reason, frame=frame), found
    assert len(found) == 1, found  # nothing else is flagged


def test_nan_allowed_where_no_face(shard_dir: Path) -> None:
    _edit_values(shard_dir, "expression", 7, np.nan)  # frame 7: no face, not interpolated
    assert validate_dir(shard_dir).ok


def test_clip_id_column_differs_from_stem(shard_dir: Path) -> None:
    def edit(t: pa.Table) -> pa.Table:
        ids = np.array(t.column("clip_id").to_pylist(), dtype=object)
        ids[3] = "other"
        return F.replace_column(t, "clip_id", ids)

    F.rewrite_table(at(shard_dir, A), edit)
    resync(shard_dir)
    assert has(problems_of(shard_dir), A, "clip_id", "clip_id differs from the file stem 'clip_a'", frame=3)


@pytest.mark.parametrize(
    ("edit", "column", "reason"),
    [
        (lambda t: t.drop_columns(["albedo"]), "albedo", "schema mismatch: missing column"),
        (
            lambda t: t.append_column("extra", pa.array(np.zeros(len(t)))),
            "extra",
            "schema mismatch: extra column",
        ),
        (
            lambda t: t.set_column(
                t.schema.get_field_index("focal_px"), "focal_px", t.column("focal_px").cast(pa.float64())
            ),
            "focal_px",
            "schema mismatch: wrong type double",
        ),
    ],
)
def test_schema_changes(
    shard_dir: Path, edit: Callable[[pa.Table], pa.Table], column: str, reason: str
) -> None:
    F.rewrite_table(at(shard_dir, A), edit)
    resync(shard_dir)
    found = problems_of(shard_dir)
    assert has(found, A, column, reason), found


def test_unknown_schema_version(shard_dir: Path) -> None:
    F.rewrite_table(at(shard_dir, A), lambda t: t, lambda m: {**m, "schema_version": 99})
    resync(shard_dir)
    assert has(problems_of(shard_dir), A, "metadata.schema_version", "unknown schema version 99")


def test_metadata_missing_keys(shard_dir: Path) -> None:
    drop = lambda m: {k: v for k, v in m.items() if k != "config_hash"}  # noqa: E731
    F.rewrite_table(at(shard_dir, A), lambda t: t, drop)
    resync(shard_dir)
    assert has(problems_of(shard_dir), A, "metadata.config_hash", "missing required metadata key")


def test_deleted_audio(shard_dir: Path) -> None:
    (at(shard_dir, "clip_a.wav")).unlink()
    found = problems_of(shard_dir)
    assert has(found, "clip_a.wav", None, "missing audio listed in manifest")
    assert has(found, "clip_a.wav", None, "missing audio: shard metadata audio.present is true")


def test_audio_duration_mismatch(shard_dir: Path) -> None:
    samples = F.write_wav(at(shard_dir, "clip_a.wav"), 40 / F.FPS + 3 / F.FPS)  # three frames too long

    def fix(doc: dict) -> None:
        doc["clips"]["clip_a"]["wav_sha256"] = sha256_file(at(shard_dir, "clip_a.wav"))

    edit_manifest(shard_dir, fix)
    found = problems_of(shard_dir)
    assert has(found, "clip_a.wav", None, "differs by more than one frame")
    assert has(found, "clip_a.wav", None, f"wav has {samples} samples")


def test_audio_within_one_frame_is_fine(shard_dir: Path) -> None:
    F.write_wav(at(shard_dir, "clip_a.wav"), 40 / F.FPS + 0.5 / F.FPS)
    unknown = lambda m: {**m, "audio": {**m["audio"], "num_samples": None}}  # noqa: E731
    F.rewrite_table(at(shard_dir, A), lambda t: t, unknown)

    def fix(doc: dict) -> None:
        doc["clips"]["clip_a"]["wav_sha256"] = sha256_file(at(shard_dir, "clip_a.wav"))
        doc["clips"]["clip_a"]["parquet_sha256"] = sha256_file(at(shard_dir, A))

    edit_manifest(shard_dir, fix)
    assert validate_dir(shard_dir).ok


def test_wav_format_and_truncation(shard_dir: Path) -> None:
    wav = at(shard_dir, "clip_a.wav")
    wav.write_bytes(wav.read_bytes()[:-1000])
    assert has(problems_of(shard_dir), "clip_a.wav", None, "wav truncated")


@pytest.mark.parametrize(
    ("edit", "file", "column", "reason"),
    [
        (lambda d: d["clips"]["clip_a"].update(rows=41), A, None, "rows 40 != manifest rows 41"),
        (lambda d: d["clips"]["clip_a"].update(rows="40"), A, None, "rows 40 != manifest rows '40'"),
        (lambda d: d["clips"]["clip_b"].update(parquet_sha256="0" * 64), "clip_b.parquet", None, "sha256"),
        (lambda d: d["clips"]["clip_a"].update(wav_sha256="0" * 64), "clip_a.wav", None, "wav sha256"),
        (lambda d: d["clips"].pop("clip_b"), "clip_b.parquet", None, "shard not listed in manifest"),
        (
            lambda d: d["clips"].update(clip_z=dict(d["clips"]["clip_b"])),
            "clip_z.parquet",
            None,
            "missing shard",
        ),
        (
            lambda d: d["clips"]["clip_a"].update(split="val"),
            MANIFEST_NAME,
            "clip_a.split",
            "not train, test",
        ),
        (lambda d: d["clips"]["clip_a"].pop("fps"), MANIFEST_NAME, "clip_a.fps", "missing manifest key"),
        (lambda d: d["clips"]["clip_a"].update(duration_s=9.0), A, None, "!= manifest duration_s 9.0"),
        (
            lambda d: d["clips"]["clip_a"].update(wav_sha256=None),
            "clip_a.wav",
            None,
            "not listed in manifest",
        ),
        (lambda d: d.update(schema_version=3), MANIFEST_NAME, None, "unknown manifest schema_version 3"),
    ],
)
def test_edited_manifest(
    shard_dir: Path, edit: Callable[[dict], None], file: str, column: str | None, reason: str
) -> None:
    edit_manifest(shard_dir, edit)
    found = problems_of(shard_dir)
    assert has(found, file, column, reason), found


def test_extra_files(shard_dir: Path) -> None:
    (shard_dir / "notes.txt").write_text("hi")
    shutil.copy(at(shard_dir, A), at(shard_dir, "clip_c.parquet"))
    (shard_dir / "_failures.jsonl").write_text("")  # auxiliary names (leading _ or .) are allowed
    found = problems_of(shard_dir)
    assert has(found, "notes.txt", None, "unexpected file")
    assert has(found, "clip_c.parquet", None, "shard not listed in manifest")
    assert has(found, "clip_c.parquet", "metadata.clip_id", "clip_id 'clip_a' != file stem 'clip_c'")
    assert not any(f == "_failures.jsonl" for f, *_ in found)


def test_missing_manifest_and_empty_dir(shard_dir: Path, tmp_path: Path) -> None:
    (shard_dir / MANIFEST_NAME).unlink()
    assert has(problems_of(shard_dir), MANIFEST_NAME, None, "missing manifest")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert problems_of(empty) == [(str(empty), None, None, "empty directory: no shards and no manifest")]
    assert CliRunner().invoke(validate, [str(empty)]).exit_code == 1


def test_every_problem_reported_with_cap(shard_dir: Path) -> None:
    def edit(t: pa.Table) -> pa.Table:
        return F.replace_column(t, "focal_px", np.full(len(t), -1.0, np.float32))

    F.rewrite_table(at(shard_dir, A), edit)
    resync(shard_dir)
    found = [p for p in validate_dir(shard_dir, max_frames=5).problems if p.column == "focal_px"]
    assert [p.frame for p in found[:5]] == [0, 1, 2, 3, 4]
    assert found[5].frame is None and "35 more frames not listed, 40 in total" in found[5].reason
    assert len([p for p in validate_dir(shard_dir, max_frames=0).problems if p.column == "focal_px"]) == 40


def test_problem_line_format(shard_dir: Path) -> None:
    _edit_values(shard_dir, "focal_px", 14, -1.0)
    result = CliRunner().invoke(validate, [str(shard_dir)])
    assert result.output.splitlines()[0] == f"{rel(A)}: focal_px: frame 14: focal length not positive"

"""Dataset folders from elsewhere: every path read from a file obeys one rule, links never lead out.

Every hostile folder is built here (tests/shards/hostile.py: rule families x seeds; set
``HDTF3D_HOSTILE_SEED=7,8`` for fresh ones). Each case asserts the exit code, exactly one
``hdtf3d: error: <file>: <reason>`` line (or the validate problem line), no traceback, that nothing
outside the folder changed (:class:`Outside` snapshot) and that no planted secret was read into the
output.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner, Result

from hdtf3d.cli import main
from hdtf3d.errors import EXIT_PROBLEMS, EXIT_SHARD, ShardError
from hdtf3d.shards.layout import MANIFEST_NAME
from hdtf3d.shards.manifest import dump_manifest
from hdtf3d.shards.validate import validate_dir
from hdtf3d.train.dataset import manifest_clips
from tests.shards.hostile import NON_STRINGS, SEEDS, Outside, hostile_names

FAMILIES = sorted(hostile_names(0, Path("/x")))


def run(*args: str) -> Result:
    return CliRunner().invoke(main, [str(a) for a in args])


def one_error_line(result: Result, code: int, file: Path | str, *words: str) -> str:
    """The command failed with ``code`` and exactly one ``hdtf3d: error: <file>: ...`` line."""
    out = result.output
    assert "Traceback" not in out and isinstance(result.exception, SystemExit), (result.exception, out)
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == code, (result.exit_code, out)
    assert len(lines) == 1 and lines[0].startswith(f"hdtf3d: error: {file}"), lines
    for word in words:
        assert word in lines[0], lines
    return lines[0]


def edit_manifest(directory: Path, edit: Any) -> None:
    """Rewrite ``_manifest.json`` through ``edit(doc)`` (the card is left as it was)."""
    path = directory / MANIFEST_NAME
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


@pytest.fixture
def folder(tmp_path: Path, factory: Any) -> tuple[Path, Outside]:
    directory = factory.make_dir(tmp_path / "DIR", 2)
    return directory, Outside.plant(tmp_path, excluded=(directory, tmp_path / "R"))


def assert_untouched(outside: Outside, before: dict, *written: Path, output: str = "") -> None:
    assert outside.snapshot() == before, "something outside the folder was written, deleted or created"
    assert outside.secret not in output
    assert not outside.leaked_into(*[p for p in written if p.exists()])


# --- one rule for names read from files ----------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("family", FAMILIES)
def test_hostile_manifest_key(folder: tuple[Path, Outside], family: str, seed: int) -> None:
    directory, outside = folder
    name = hostile_names(seed, outside.folder)[family]
    edit_manifest(directory, lambda d: d["clips"].__setitem__(name, d["clips"].pop("clip_a")))
    before = outside.snapshot()
    report = validate_dir(directory)
    bad = [str(p) for p in report.problems if p.column == "clips"]
    assert len(bad) == 1 and bad[0].startswith("_manifest.json: clips: clip id") and "\n" not in bad[0]
    assert not any(str(p).startswith(("frames/..", "audio/..", "/")) for p in report.problems)
    result = run("validate", directory)
    assert result.exit_code == EXIT_PROBLEMS and "Traceback" not in result.output
    one_error_line(run("card", directory), EXIT_SHARD, directory / MANIFEST_NAME, "clip id")
    with pytest.raises(ShardError, match="clip id"):
        manifest_clips(directory)
    assert_untouched(outside, before, directory, output=result.output)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("key", ["parquet", "wav"])
@pytest.mark.parametrize("family", FAMILIES)
def test_hostile_entry_path(folder: tuple[Path, Outside], family: str, key: str, seed: int) -> None:
    directory, outside = folder
    name = hostile_names(seed, outside.folder)[family]
    edit_manifest(directory, lambda d: d["clips"]["clip_a"].__setitem__(key, name))
    before, card = outside.snapshot(), (directory / "README.md").read_bytes()
    report = validate_dir(directory)
    assert not report.ok and any(p.column == f"clip_a.{key}" for p in report.problems), report.problems
    line = one_error_line(run("card", directory), EXIT_SHARD, directory / MANIFEST_NAME, f"clip_a.{key}")
    assert "\n" not in line
    assert (directory / "README.md").read_bytes() == card  # no card naming that path was written
    assert_untouched(outside, before, directory)


@pytest.mark.parametrize("value", NON_STRINGS[:-2] + ["", "frames/../../../etc/passwd"], ids=repr)
def test_entry_paths_of_the_wrong_type(folder: tuple[Path, Outside], value: object) -> None:
    directory, outside = folder
    edit_manifest(directory, lambda d: d["clips"]["clip_a"].__setitem__("parquet", value))
    report = validate_dir(directory)
    assert not report.ok
    result = run("card", directory)
    if value is None:  # a null path names no file: the card is written, validate reports the mismatch
        assert result.exit_code == 0
    else:
        one_error_line(result, EXIT_SHARD, directory / MANIFEST_NAME, "clip_a.parquet")


@pytest.mark.parametrize(
    "entry",
    ["a string", 7, None, ["frames/clip_a.parquet"], {}, {"rows": "many"}, {"track": "x"}, {"split": [1]}],
    ids=["string", "number", "null", "list", "no-keys", "rows-string", "track-string", "split-list"],
)
def test_entries_of_the_wrong_type(folder: tuple[Path, Outside], entry: object) -> None:
    directory, _ = folder

    def edit(doc: dict) -> None:
        doc["clips"]["clip_a"] = {**doc["clips"]["clip_a"], **entry} if isinstance(entry, dict) and entry \
            else entry  # fmt: skip

    edit_manifest(directory, edit)
    result = run("validate", directory)
    assert result.exit_code == EXIT_PROBLEMS and "Traceback" not in result.output, result.output
    assert "clip_a" in result.output and "OK" not in result.output.splitlines()[-1]
    one_error_line(run("card", directory), EXIT_SHARD, directory / MANIFEST_NAME, "clip_a")
    assert json.loads(run("validate", directory, "--json").stdout)["ok"] is False


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("family", FAMILIES)
def test_hostile_footer_clip_id(folder: tuple[Path, Outside], factory: Any, family: str, seed: int) -> None:
    directory, outside = folder
    name = hostile_names(seed, outside.folder)[family]
    shard = directory / "frames" / "clip_b.parquet"
    factory.rewrite_table(shard, lambda t: t, lambda m: {**m, "clip_id": name})
    report_dir = directory.parent / "R"
    before = outside.snapshot()
    result = run("report", directory, "-o", report_dir)
    one_error_line(result, EXIT_SHARD, shard, "footer clip_id")
    assert not report_dir.exists() or not any(report_dir.iterdir())
    assert any(p.column == "metadata.clip_id" for p in validate_dir(directory).problems)
    assert_untouched(outside, before, directory, report_dir, output=result.output)


def test_report_never_writes_through_links_in_its_output(folder: tuple[Path, Outside]) -> None:
    directory, outside = folder
    report_dir = directory.parent / "R"
    report_dir.mkdir()
    for name in ("index.html", "report.json", "clip_a_timeline.png"):
        os.symlink(outside.folder / "canary.txt", report_dir / name)
    before = outside.snapshot()
    result = run("report", directory, "-o", report_dir)
    assert result.exit_code == 0, result.output
    assert not (report_dir / "index.html").is_symlink()
    assert_untouched(outside, before, directory)


# --- links out of the folder -----------------------------------------------------------------------


def _link_shard(directory: Path, outside: Outside) -> Path:
    target = outside.folder / "clip_a.parquet"
    os.replace(directory / "frames" / "clip_a.parquet", target)
    os.symlink(target, directory / "frames" / "clip_a.parquet")
    return target


def _link_wav(directory: Path, outside: Outside) -> Path:
    target = outside.folder / "clip_a.wav"
    os.replace(directory / "audio" / "clip_a.wav", target)
    os.symlink(target, directory / "audio" / "clip_a.wav")
    return target


def _link_frames_dir(directory: Path, outside: Outside) -> Path:
    target = outside.folder / "frames"
    os.replace(directory / "frames", target)
    os.symlink(target, directory / "frames")
    return target


def _link_in_the_middle(directory: Path, outside: Outside) -> Path:
    """frames/clip_a.parquet -> ../via/clip_a.parquet, where DIR/via is a link to the outside folder."""
    target = outside.folder / "clip_a.parquet"
    os.replace(directory / "frames" / "clip_a.parquet", target)
    os.symlink(outside.folder, directory / "via")
    os.symlink("../via/clip_a.parquet", directory / "frames" / "clip_a.parquet")
    return target


LINKS = {"shard": _link_shard, "wav": _link_wav, "frames-dir": _link_frames_dir,
         "middle": _link_in_the_middle}  # fmt: skip


@pytest.mark.parametrize("kind", sorted(LINKS))
def test_links_out_of_the_folder(folder: tuple[Path, Outside], kind: str) -> None:
    directory, outside = folder
    LINKS[kind](directory, outside)
    before = outside.snapshot()
    problems = [str(p) for p in validate_dir(directory).problems]
    assert any("symbolic link to" in p and "outside the dataset folder" in p for p in problems), problems
    result = run("validate", directory)
    assert result.exit_code == EXIT_PROBLEMS and "Traceback" not in result.output
    if kind != "wav":
        line = one_error_line(run("report", directory, "-o", directory.parent / "R"), EXIT_SHARD, "")
        assert "outside" in line
    with pytest.raises(ShardError, match="outside"):
        manifest_clips(directory)
    assert_untouched(outside, before, directory, directory.parent / "R", output=result.output)


def test_links_inside_the_folder_are_fine(folder: tuple[Path, Outside]) -> None:
    directory, _ = folder
    (directory / "frames" / "clip_a.parquet").rename(directory / "frames" / "real.bin")
    os.symlink("real.bin", directory / "frames" / "clip_a.parquet")
    problems = [str(p) for p in validate_dir(directory).problems]
    assert problems == ["frames/real.bin: unexpected file"], problems
    assert manifest_clips(directory)[0][0][0] == "clip_a"


@pytest.mark.parametrize("target", ["outside-manifest", "dev-zero", "dangling"])
def test_linked_manifest_is_never_followed(folder: tuple[Path, Outside], target: str) -> None:
    directory, outside = folder
    manifest = directory / MANIFEST_NAME
    doc = json.loads(manifest.read_text())
    doc["clips"]["evil"] = {**doc["clips"]["clip_a"], "speaker": outside.secret}
    (outside.folder / "_manifest.json").write_bytes(dump_manifest(doc))
    manifest.unlink()
    to = {"outside-manifest": outside.folder / "_manifest.json", "dev-zero": Path("/dev/zero"),
          "dangling": outside.folder / "nothing.json"}[target]  # fmt: skip
    os.symlink(to, manifest)
    before = outside.snapshot()
    result = run("validate", directory)
    assert result.exit_code == EXIT_PROBLEMS and "Traceback" not in result.output
    assert "_manifest.json: is a symbolic link: refusing to follow it" in result.output, result.output
    for args in (("card", directory), ("train", directory, "--out", directory.parent / "R", "--steps", "1")):
        one_error_line(run(*args), EXIT_SHARD, manifest)
    assert_untouched(outside, before, directory, output=result.output)


def test_manifest_fifo_does_not_hang_validate(folder: tuple[Path, Outside]) -> None:
    import subprocess
    import sys

    directory, _ = folder
    (directory / MANIFEST_NAME).unlink()
    os.mkfifo(directory / MANIFEST_NAME)
    proc = subprocess.run([sys.executable, "-m", "hdtf3d", "validate", str(directory)], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert proc.returncode == EXIT_PROBLEMS and "Traceback" not in proc.stderr
    assert "_manifest.json: is not a regular file" in proc.stdout, proc.stdout
    one_error_line(run("card", directory), EXIT_SHARD, directory / MANIFEST_NAME, "not a regular file")


def test_shard_and_wav_fifos_are_reported(folder: tuple[Path, Outside]) -> None:
    directory, _ = folder
    (directory / "audio" / "clip_a.wav").unlink()
    os.mkfifo(directory / "audio" / "clip_a.wav")
    problems = [str(p) for p in validate_dir(directory).problems]
    assert "audio/clip_a.wav: unexpected special file (FIFO, device or socket)" in problems, problems


def test_symlinked_subfolders_refuse_writes(folder: tuple[Path, Outside]) -> None:
    from hdtf3d.shards.layout import ShardLayout

    directory, outside = folder
    _link_frames_dir(directory, outside)
    with pytest.raises(ShardError, match="symbolic link"):
        ShardLayout.for_writing(directory)
    one_error_line(run("card", directory), EXIT_SHARD, directory / "frames", "symbolic link")


@pytest.mark.parametrize("family", ["dotdot_prefix", "absolute", "windows_drive_backslash", "bidi_override"])
def test_migrate_refuses_hostile_v1_keys(tmp_path: Path, factory: Any, family: str) -> None:
    directory = factory.make_dir(tmp_path / "V1", 1)
    outside = Outside.plant(tmp_path, excluded=(directory, tmp_path / "NEW"))
    name = hostile_names(0, outside.folder)[family]
    edit_manifest(directory, lambda d: d["clips"].__setitem__(name, d["clips"]["clip_a"]))
    before = outside.snapshot()
    one_error_line(run("migrate", directory, "-o", tmp_path / "NEW"), EXIT_SHARD, directory, "clip id")
    assert not (tmp_path / "NEW").exists()
    assert_untouched(outside, before, directory)


@pytest.mark.parametrize("seed", SEEDS)
def test_card_cells_cannot_reshape_the_card(folder: tuple[Path, Outside], seed: int) -> None:
    directory, outside = folder
    names = hostile_names(seed, outside.folder)
    injected = "\n".join(["x", "---", "configs:", f"- data_files: {names['absolute']}",
                          names["bidi_override"]])  # fmt: skip

    def edit(doc: dict) -> None:
        doc["clips"]["clip_a"].update(speaker=injected, config_hash=names["newline"])
        doc["clips"]["clip_a"]["source"]["path"] = f"/v/{names['escape_sequence']}.mp4"

    edit_manifest(directory, edit)
    assert run("card", directory).exit_code == 0
    card = (directory / "README.md").read_text()
    front = card.split("---\n")[1]
    assert '"frames/clip_a.parquet"' in front and names["absolute"] not in front and "\x1b" not in card
    row = next(line for line in card.splitlines() if line.startswith("| clip_a |"))
    assert "\\n---\\n" in row and "\\u202e" in row
    assert not [p for p in validate_dir(directory).problems if p.file == "README.md"]  # card matches


def test_card_and_ledger_fifos_do_not_hang(folder: tuple[Path, Outside]) -> None:
    import subprocess
    import sys

    directory, _ = folder
    (directory / "README.md").unlink()
    os.mkfifo(directory / "README.md")
    os.mkfifo(directory / "_failures.jsonl")
    cmd = [sys.executable, "-m", "hdtf3d"]
    proc = subprocess.run([*cmd, "validate", str(directory)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == EXIT_PROBLEMS and "Traceback" not in proc.stderr
    assert "README.md: unreadable dataset card: is not a regular file" in proc.stdout, proc.stdout
    proc = subprocess.run([*cmd, "report", str(directory), "-o", str(directory.parent / "R")],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("hdtf3d: error")]
    assert proc.returncode == EXIT_SHARD and "Traceback" not in proc.stderr
    ledger = directory / "_failures.jsonl"
    assert errors == [f"hdtf3d: error: {ledger}: is not a regular file (a FIFO, device or directory): "
                      "refusing to read it"], proc.stderr  # fmt: skip


def test_manifest_key_naming_a_real_outside_shard(folder: tuple[Path, Outside]) -> None:
    """The reported case: key ``../../OUTSIDE/evil`` with a real shard and wav at OUTSIDE/evil.*."""
    import shutil

    directory, outside = folder
    shutil.copyfile(directory / "frames" / "clip_a.parquet", outside.folder / "evil.parquet")
    shutil.copyfile(directory / "audio" / "clip_a.wav", outside.folder / "evil.wav")
    key = f"../../{outside.folder.name}/evil"
    assert (directory / "frames" / f"{key}.parquet").resolve() == outside.folder / "evil.parquet"
    edit_manifest(directory, lambda d: d["clips"].__setitem__(key, d["clips"]["clip_a"]))
    video = directory.parent / "videos" / "clip_z.mp4"  # never decoded: the manifest is refused first
    video.parent.mkdir()
    video.write_bytes(b"")
    before = outside.snapshot()
    assert any(p.column == "clips" for p in validate_dir(directory).problems)
    for args in (("train", directory, "--out", directory.parent / "R", "--steps", "1"),
                 ("dataset", video, "-o", directory)):  # fmt: skip
        one_error_line(run(*args), EXIT_SHARD, directory / MANIFEST_NAME, "clip id")
    with pytest.raises(ShardError, match="clip id"):  # what evaluate and emotion-template read through
        manifest_clips(directory, need_audio=False)
    assert_untouched(outside, before, directory)


@pytest.mark.parametrize("family", FAMILIES[:4])
def test_track_refuses_an_unsafe_manifest_before_any_work(folder: tuple[Path, Outside], family: str) -> None:
    """``track -o DIR`` into a folder whose manifest is unsafe fails before decoding: nothing published."""
    from tests.conftest import DEMO_CLIP

    directory, outside = folder
    name = hostile_names(0, outside.folder)[family]
    edit_manifest(directory, lambda d: d["clips"].__setitem__(name, d["clips"].pop("clip_a")))
    before, shards = outside.snapshot(), sorted((directory / "frames").iterdir())
    result = run("track", DEMO_CLIP, "-o", directory, "--end", "0.2", "--no-progress")
    one_error_line(result, EXIT_SHARD, directory / MANIFEST_NAME, "clip id")
    assert sorted((directory / "frames").iterdir()) == shards  # nothing published
    assert_untouched(outside, before, directory, output=result.output)

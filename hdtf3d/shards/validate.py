"""Validate a dataset folder (layout v2, or v1 flat): files vs manifest, checksums, audio, card, frames.

Folder rules: every shard (``frames/<clip>.parquet``; v1: ``<clip>.parquet``) is listed in
``_manifest.json`` and vice versa; a listed ``wav_sha256`` needs the clip's wav (16-bit PCM mono 16 kHz)
and an unlisted wav is a problem; rows, fps, duration and SHA-256 checksums match the manifest; the audio
lasts as long as the frames (last timestamp + 1/fps) within one frame. Version 2 also checks every footer
fact the manifest repeats (demo flag, assets, resolution, source, config hash, track summary), the
entries' relative paths, and that the dataset card ``README.md`` is the one the manifest generates.
Names starting with ``_`` or ``.`` are auxiliary and ignored, except leftover temp files of interrupted
writes; any other file is unexpected. Problems name files relative to the folder (``frames/a.parquet``).
"""

from __future__ import annotations

import math
import os
import wave
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdtf3d.clip_ids import clip_id_problem
from hdtf3d.errors import ShardError
from hdtf3d.safe_paths import inside_problem
from hdtf3d.shards.card import card_problem
from hdtf3d.shards.layout import AUDIO_DIR, CARD_NAME, FRAMES_DIR, ShardLayout, is_temp_name
from hdtf3d.shards.manifest import (
    FOOTER_KEYS,
    MANIFEST_NAME,
    OPTIONAL_FOOTER_KEYS,
    SPLITS,
    entry_keys,
    footer_facts,
    frames_duration,
    parse_manifest,
    sha256_file,
)
from hdtf3d.shards.problems import MAX_FRAMES_PER_CHECK, Problem, Problems
from hdtf3d.shards.shard_checks import ShardInfo, check_shard, validate_shard

__all__ = ["Problem", "ValidationReport", "validate_clip", "validate_dir", "validate_shard"]

WAV_RATE = 16000
WAV_WIDTH = 2  # bytes per sample (16-bit PCM)
DURATION_TOL_S = 1e-3  # manifest duration_s vs the shard's own frames


@dataclass
class ValidationReport:
    """Result of :func:`validate_dir`.

    Attributes:
        directory: the validated directory.
        problems: every problem found (empty when valid).
        clips: number of clips seen (manifest entries and shards together).
        frames: rows in the shards that could be read.
    """

    directory: Path
    problems: list[Problem] = field(default_factory=list)
    clips: int = 0
    frames: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        """One line: ``<dir>: OK, 2 clips, 400 frames`` or ``<dir>: 3 problems in 2 files (...)``."""
        seen = f"{self.clips} clips, {self.frames} frames"
        if self.ok:
            return f"{self.directory}: OK, {seen}"
        files = len({p.file for p in self.problems})
        return f"{self.directory}: {len(self.problems)} problems in {files} files ({seen})"

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict: ``{"directory", "ok", "clips", "frames", "problems": [...], "summary"}``."""
        return {
            "directory": str(self.directory),
            "ok": self.ok,
            "clips": self.clips,
            "frames": self.frames,
            "problems": [p.to_json() for p in self.problems],
            "summary": self.summary(),
        }


def _check_wav(path: Path, fps: float, last_ts: float, samples: Any, out: Problems) -> None:
    """Format (16-bit mono 16 kHz), completeness, sample count (``samples``: the shard metadata's
    ``audio.num_samples`` or None) and duration vs the frames (within one frame)."""
    try:
        with wave.open(str(path), "rb") as w:
            params = w.getparams()
            data = w.readframes(params.nframes)
    except (OSError, EOFError, wave.Error) as exc:
        out.add(None, f"unreadable wav: {exc}")
        return
    if (params.nchannels, params.sampwidth, params.framerate) != (1, WAV_WIDTH, WAV_RATE):
        out.add(
            None,
            f"wav must be 16-bit PCM mono {WAV_RATE} Hz "
            f"(got {params.nchannels} ch, {8 * params.sampwidth} bit, {params.framerate} Hz)",
        )
        return
    frame_bytes = params.nchannels * params.sampwidth
    if len(data) != params.nframes * frame_bytes:
        out.add(
            None,
            f"wav truncated: header says {params.nframes} samples, data holds {len(data) // frame_bytes}",
        )
        return
    if isinstance(samples, int) and samples != params.nframes:
        out.add(None, f"wav has {params.nframes} samples, shard metadata audio.num_samples says {samples}")
    if not (math.isfinite(fps) and fps > 0 and math.isfinite(last_ts)):
        return  # the shard's own problems are already reported
    audio_s = params.nframes / params.framerate
    video_s = frames_duration(last_ts, fps)
    if abs(audio_s - video_s) > 1.0 / fps:
        out.add(
            None, f"audio duration {audio_s:.3f}s vs frames {video_s:.3f}s: differs by more than one frame"
        )


def _check_audio_metadata(info: ShardInfo, wav: Path | None, out: Problems) -> None:
    """The shard metadata's ``audio`` block ({"present", "num_samples", ...}) vs the wav on disk."""
    audio = info.metadata.get("audio")
    audio = audio if isinstance(audio, dict) else {}
    present = audio.get("present")
    if present is True and wav is None:
        out.add(None, "missing audio: shard metadata audio.present is true")
    elif present is False and wav is not None:
        out.add(None, "audio file present but shard metadata audio.present is false")
    if wav is not None:
        fps = info.metadata.get("fps")
        fps_f = float(fps) if isinstance(fps, (int, float)) else math.nan
        _check_wav(wav, fps_f, info.last_timestamp_s, audio.get("num_samples"), out)


def _check_entry(clip_id: str, entry: Any, layout: ShardLayout, out: Problems) -> bool:
    """Manifest entry structure (and v2 relative paths); False when unusable."""
    if not isinstance(entry, dict):
        out.add(clip_id, "manifest entry is not an object")
        return False
    ok = True
    if layout.version == 2:
        expected = {
            "parquet": layout.relative(layout.shard(clip_id)),
            "wav": layout.relative(layout.wav(clip_id)),
        }
        if "parquet" in entry and entry["parquet"] != expected["parquet"]:
            out.add(f"{clip_id}.parquet", f"path {entry['parquet']!r} != {expected['parquet']!r}")
        wav_ok = entry.get("wav") in (None, expected["wav"]) and (entry.get("wav") is None) == (
            entry.get("wav_sha256") is None
        )
        if "wav" in entry and not wav_ok:
            out.add(f"{clip_id}.wav", f"path {entry['wav']!r} != {expected['wav']!r} (or null without audio)")
    for key in entry_keys(layout.version):
        if key not in entry:
            out.add(f"{clip_id}.{key}", "missing manifest key")
            ok = False
    if entry.get("split", None) not in SPLITS:
        out.add(f"{clip_id}.split", f"split {entry.get('split')!r} is not train, test or null")
    return ok


def _compare(clip_id: str, entry: dict[str, Any], info: ShardInfo, out: Problems) -> None:
    """Shard facts vs its manifest entry (problems are reported against the shard file)."""
    if entry["rows"] != info.num_rows:  # repr: a string "75" must not read as the number 75
        out.add(None, f"rows {info.num_rows} != manifest rows {entry['rows']!r}")
    fps = info.metadata.get("fps")
    if isinstance(fps, (int, float)) and fps != entry["fps"]:
        out.add("metadata.fps", f"fps {fps} != manifest fps {entry['fps']!r}")
    if isinstance(fps, (int, float)) and fps > 0 and math.isfinite(info.last_timestamp_s):
        duration = frames_duration(info.last_timestamp_s, fps)
        if (
            not isinstance(entry["duration_s"], (int, float))
            or abs(duration - entry["duration_s"]) > DURATION_TOL_S
        ):
            out.add(None, f"duration {duration:.6f}s != manifest duration_s {entry['duration_s']!r}")
    if "track" not in entry:
        return  # a version-1 entry repeats nothing else from the footer
    facts = footer_facts(info.metadata)
    for key in (*FOOTER_KEYS[1:], *(k for k in OPTIONAL_FOOTER_KEYS if k in facts or k in entry)):
        if entry.get(key) != facts.get(key):
            footer = facts.get(key)
            out.add(None, f"manifest {key} {entry.get(key)!r} disagrees with the shard footer {footer!r}")


def _disp(name: str) -> str:
    """A listed file name as one printable line (``a\\nb`` for a name holding a newline)."""
    return name if name.isprintable() else ascii(name)[1:-1]


def _kind(p: Path) -> str:
    if p.is_dir():
        return "directory"
    return "file" if p.is_file() else "special file (FIFO, device or socket)"


def _leaves(root: Path, p: Path, name: str, out: Problems) -> bool:
    """True (and reported) when ``p`` is a symbolic link that resolves outside the dataset folder: such a
    file or folder is never read (:func:`hdtf3d.safe_paths.inside_problem`)."""
    if not p.is_symlink() or inside_problem(root, p) is None:
        return False
    out.items.append(Problem(name, None, None, f"symbolic link to {os.path.realpath(p)}, outside the "
                                               "dataset folder: not read"))  # fmt: skip
    return True


def _named(p: Path, out: Problems, prefix: str = "") -> bool:
    """True when the file's stem is a valid clip id; else reported (``frames/a<newline>b.parquet``...)."""
    problem = clip_id_problem(p.stem)
    if problem is not None:
        out.items.append(Problem(prefix + _disp(p.name), None, None, f"file name: clip id {problem}"))
    return problem is None


def _scan(root: Path, folder: Path, suffix: str, prefix: str, out: Problems) -> dict[str, Path]:
    """Files ``*<suffix>`` of ``folder`` by stem; temp leftovers, links out of ``root`` and other entries
    are reported."""
    found: dict[str, Path] = {}
    try:
        entries = sorted(folder.iterdir())
    except OSError as exc:
        raise ShardError(folder, f"cannot list directory: {exc.strerror or exc}") from exc
    for p in entries:
        name = prefix + _disp(p.name)
        if is_temp_name(p.name):
            out.items.append(Problem(name, None, None, "leftover temp file of an interrupted write"))
        elif _leaves(root, p, name, out):
            continue
        elif p.is_file() and p.suffix == suffix:
            if _named(p, out, prefix):
                found[p.stem] = p
        else:
            out.items.append(Problem(name, None, None, f"unexpected {_kind(p)}"))
    return found


def _classify(layout: ShardLayout, dir_out: Problems) -> tuple[dict[str, Path], dict[str, Path], bool]:
    """Shards and wavs by stem, and whether a manifest exists; other entries are reported."""
    directory = layout.root
    shards: dict[str, Path] = {}
    wavs: dict[str, Path] = {}
    has_manifest = False
    try:
        entries = sorted(directory.iterdir())
    except OSError as exc:
        raise ShardError(directory, f"cannot list directory: {exc.strerror or exc}") from exc
    for p in entries:
        if is_temp_name(p.name):
            leftover = "leftover temp file of an interrupted write"
            dir_out.items.append(Problem(_disp(p.name), None, None, leftover))
        elif not p.name.startswith(("_", ".")) and _leaves(directory, p, _disp(p.name), dir_out):
            continue
        elif p.name == MANIFEST_NAME:
            has_manifest = True
        elif p.name.startswith(("_", ".")):
            continue
        elif layout.version == 2 and p.name == CARD_NAME and p.is_file():
            continue  # checked against the manifest
        elif layout.version == 2 and p.name == FRAMES_DIR and p.is_dir():
            shards = _scan(directory, p, ".parquet", f"{FRAMES_DIR}/", dir_out)
        elif layout.version == 2 and p.name == AUDIO_DIR and p.is_dir():
            wavs = _scan(directory, p, ".wav", f"{AUDIO_DIR}/", dir_out)
        elif layout.version == 1 and p.is_file() and p.suffix in (".parquet", ".wav") and _named(p, dir_out):
            (shards if p.suffix == ".parquet" else wavs)[p.stem] = p
        else:
            dir_out.items.append(Problem(_disp(p.name), None, None, f"unexpected {_kind(p)}"))
    return shards, wavs, has_manifest


def _usable_entries(clips: dict[str, Any], out: Problems) -> dict[str, Any]:
    """The manifest's entries whose key is a valid clip id and whose value is not null; the others are
    reported and left out (such a key names no file of this folder: ``../x``, ``/x``, ...)."""
    usable = {}
    for clip_id, entry in clips.items():
        problem = clip_id_problem(clip_id)
        if problem is not None:
            out.add("clips", f"clip id {clip_id[:80]!r} {problem}: entry not used")
        elif entry is None:
            out.add(clip_id, "manifest entry is not an object (a JSON null)")
        else:
            usable[clip_id] = entry
    return usable


def validate_dir(directory: Path, max_frames: int = MAX_FRAMES_PER_CHECK) -> ValidationReport:
    """Check a dataset folder (layout v2 or v1) and every file in it; reports every problem found.

    Args:
        directory: the dataset folder.
        max_frames: per (file, column, reason), frames listed one by one before the rest are counted
            (<= 0: list all).

    Raises:
        ShardError: ``directory`` does not exist, is not a directory or cannot be listed.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise ShardError(directory, "not a directory")
    layout = ShardLayout.of(directory)
    report = ValidationReport(directory)
    dir_out = Problems(str(directory), max_frames)
    shards, wavs, has_manifest = _classify(layout, dir_out)
    clips: dict[str, Any] = {}
    man_out = Problems(MANIFEST_NAME, max_frames)
    card_out = Problems(CARD_NAME, max_frames)
    if not has_manifest and not shards:
        dir_out.add(None, "empty directory: no shards and no manifest")
    elif not has_manifest:
        man_out.add(None, "missing manifest (the directory has shards)")
    else:
        try:
            doc = parse_manifest(layout.manifest)
            clips = _usable_entries(doc["clips"], man_out)
            if layout.version == 2:
                problem = card_problem(directory, doc)
                if problem is not None:
                    card_out.add(None, problem)
        except ShardError as exc:
            man_out.add(None, exc.reason)
        if has_manifest and not clips and not shards and not man_out.items:
            man_out.add(None, "empty dataset: the manifest lists no clips")
    problems = dir_out.items + man_out.items + card_out.items
    names = sorted(set(clips) | set(shards) | set(wavs))
    report.clips = len(set(clips) | set(shards))
    for clip_id in names:
        problems += _validate_clip(
            clip_id,
            clips.get(clip_id),
            shards.get(clip_id),
            wavs,
            layout,
            max_frames,
            report,
            has_manifest and not man_out.items,
        )
    report.problems = problems
    return report


def validate_clip(layout: ShardLayout, clip_id: str, entry: dict[str, Any],
                  max_frames: int = MAX_FRAMES_PER_CHECK) -> list[Problem]:
    """The per-clip checks of :func:`validate_dir` for one clip of ``layout`` (its entry's keys and paths,
    the shard and every frame, the wav, checksums, footer facts) against ``entry`` held in memory, as the
    manifest will hold it; what a clip is checked with before it is published (``shards.publish``)."""
    shard, wav = layout.shard(clip_id), layout.wav(clip_id)
    wavs = {clip_id: wav} if wav.is_file() else {}
    report = ValidationReport(layout.root)
    found = shard if shard.is_file() else None
    return _validate_clip(clip_id, entry, found, wavs, layout, max_frames, report, True)


def _validate_clip(
    clip_id: str,
    entry: Any,
    shard: Path | None,
    wavs: dict[str, Path],
    layout: ShardLayout,
    max_frames: int,
    report: ValidationReport,
    manifest_ok: bool,
) -> list[Problem]:
    """All problems of one clip: its manifest entry, shard and wav."""
    man_out = Problems(MANIFEST_NAME, max_frames)
    shard_out = Problems(layout.relative(layout.shard(clip_id)), max_frames)
    wav_out = Problems(layout.relative(layout.wav(clip_id)), max_frames)
    listed = entry is not None and _check_entry(clip_id, entry, layout, man_out)
    wav = wavs.get(clip_id)
    if shard is None:
        if entry is not None:
            shard_out.add(None, "missing shard listed in manifest")
        elif wav is not None:
            wav_out.add(None, "audio file without a shard")
    else:
        info = check_shard(shard, shard_out)
        if info is not None:
            report.frames += info.num_rows
        if manifest_ok and entry is None:
            shard_out.add(None, "shard not listed in manifest")
        if listed and info is not None:
            _compare(clip_id, entry, info, shard_out)
        if listed and sha256_file(shard) != entry["parquet_sha256"]:
            shard_out.add(None, "parquet sha256 does not match the manifest")
        if info is not None:
            _check_audio_metadata(info, wav, wav_out)
    if listed:
        expected_wav = entry["wav_sha256"]
        if expected_wav is not None and wav is None:
            wav_out.add(None, "missing audio listed in manifest")
        elif expected_wav is None and wav is not None:
            wav_out.add(None, "audio file not listed in manifest (wav_sha256 is null)")
        elif wav is not None and sha256_file(wav) != expected_wav:
            wav_out.add(None, "wav sha256 does not match the manifest")
    return man_out.items + shard_out.items + wav_out.items

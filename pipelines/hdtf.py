"""Parse the official HDTF annotation files (github.com/MRzzm/HDTF, folder ``HDTF_dataset``) into clips.

For each subset ``xx`` in ``RD`` (radio), ``WDA`` (White House Democrats), ``WRA`` (Republicans):

- ``xx_annotion_time.txt``: ``Radio11.mp4 00:30-01:00 01:30-02:30`` — the clip intervals of one source
  video, ``mm:ss`` or ``hh:mm:ss`` (fractional seconds accepted). Required for a subset to count.
- ``xx_crop_wh.txt``: ``Radio11_0.mp4 x w y h`` — the crop of clip 0 as HDTF's ``download.py`` applies it
  (``ffmpeg crop=w:h:x:y``).
- ``xx_crop_ratio.txt``: ``Radio11_0.mp4 1.2``; ``xx_resolution.txt``: ``Radio11.mp4 720`` (source height);
  ``xx_video_url.txt``: ``Radio11 https://...``. All optional.

Interval ``k`` (from 0) of video ``Radio11`` in subset ``RD`` becomes clip ``RD_Radio11_<k>``, decoded
straight from the source video between its start and end (nothing is re-encoded to disk). Crop size,
crop ratio, resolution and URL are kept in :attr:`HdtfClip.metadata`; tracking runs on full frames (the
face tracker finds the face itself), so the crops are informational.

Files on disk are matched to annotations by stem, first as ``<xx>_<name>`` (what HDTF's ``download.py``
saves under ``_videos_raw/``), then as the bare ``<name>`` (only when exactly one subset annotates that
name). When the source video is absent but a pre-cut clip is present — ``<xx>_<name>_<kkk>`` (download.py's
output, e.g. ``RD_Radio11_000.mp4``) or ``<xx>_<name>_<k>`` — the whole pre-cut file is used for clip ``k``.
Videos named in the annotations but found nowhere are listed in :attr:`HdtfMatch.missing` (not fatal).

Real files have quirks (byte-order marks, blank lines, trailing spaces, Windows line ends, tabs); they are
tolerated. Malformed lines are reported as ``file:line: reason`` in ``problems`` and skipped, and so are
video names that could not name a clip's files (``../x``, ``/x``, control characters: the rule of
:func:`hdtf3d.clip_ids.clip_id_problem`). Annotation files are read bounded, never as a FIFO or device
or through a link out of the folder.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdtf3d.clip_ids import clip_id_problem
from hdtf3d.errors import HDTF3DError
from hdtf3d.safe_paths import check_inside, read_regular
from hdtf3d.shards.manifest import speaker_of

SUBSETS = ("RD", "WDA", "WRA")
MAX_ANNOTATION_BYTES = 16 << 20  #: largest annotation file read (HDTF's own are a few KB)
_TIME = re.compile(r"^(?:(\d+):)?(\d{1,2}):(\d{1,2}(?:\.\d+)?)$")


@dataclass(frozen=True)
class CropWH:
    """An HDTF crop box in source pixels: ``crop=w:h:x:y`` (file order: ``x w y h``)."""

    x: int
    w: int
    y: int
    h: int


@dataclass
class HdtfVideo:
    """One annotated source video of one subset."""

    subset: str  #: "RD", "WDA" or "WRA"
    name: str  #: annotation name without ``.mp4``, e.g. "Radio11"
    intervals: list[tuple[float, float]]  #: clip k = intervals[k] = (start_s, end_s)
    resolution: int | None = None  #: source height from ``xx_resolution.txt``
    url: str | None = None  #: from ``xx_video_url.txt``
    crops: dict[int, CropWH] = field(default_factory=dict)  #: clip index -> crop box
    crop_ratios: dict[int, float] = field(default_factory=dict)  #: clip index -> crop ratio

    @property
    def key(self) -> str:
        """``<subset>_<name>``, unique over all subsets (the prefix of every clip id)."""
        return f"{self.subset}_{self.name}"


@dataclass
class HdtfAnnotations:
    """Everything parsed from an annotation folder."""

    videos: dict[str, HdtfVideo]  #: by :attr:`HdtfVideo.key`, in file order
    problems: list[str]  #: ``file:line: reason`` for every skipped line


@dataclass(frozen=True)
class HdtfClip:
    """One clip to track: a time range of a source video, or a whole pre-cut file."""

    clip_id: str  #: ``<subset>_<name>_<k>``
    video: Path
    start_s: float | None  #: None for a pre-cut file (whole file)
    end_s: float | None
    speaker: str  #: grouping key for the train/test split
    metadata: dict[str, Any]  #: subset, name, index, source, crop_wh, crop_ratio, resolution, url


@dataclass
class HdtfMatch:
    """Annotations matched against the files found on disk."""

    clips: list[HdtfClip]  #: sorted by clip id
    missing: list[str]  #: video keys annotated but found nowhere on disk
    unannotated: list[Path]  #: input files no annotation refers to (not processed)
    problems: list[str]  #: ambiguous matches, in the ``file: reason`` form


def parse_time(text: str) -> float:
    """``mm:ss`` or ``hh:mm:ss`` (seconds may be fractional) -> seconds; ValueError when malformed."""
    m = _TIME.match(text)
    if not m:
        raise ValueError(f"bad time {text!r} (want mm:ss or hh:mm:ss)")
    hours, minutes, seconds = int(m.group(1) or 0), int(m.group(2)), float(m.group(3))
    if seconds >= 60 or (m.group(1) is not None and minutes >= 60):
        raise ValueError(f"bad time {text!r} (minutes/seconds must be < 60)")
    return hours * 3600.0 + minutes * 60.0 + seconds


def parse_interval(text: str) -> tuple[float, float]:
    """``00:30-01:00`` -> (30.0, 60.0); ValueError when malformed or empty."""
    parts = text.split("-")
    if len(parts) != 2:
        raise ValueError(f"bad interval {text!r} (want start-end)")
    start, end = parse_time(parts[0]), parse_time(parts[1])
    if end <= start:
        raise ValueError(f"empty interval {text!r} (end must be after start)")
    return start, end


def _records(path: Path) -> list[tuple[int, list[str]]]:
    """Non-blank lines of an annotation file as (line number, fields); BOM/CRLF/spaces tolerated."""
    check_inside(path.parent, path, HDTF3DError)  # never a link out of the annotation folder
    raw = read_regular(path, MAX_ANNOTATION_BYTES, HDTF3DError, follow_symlinks=True)  # no FIFO/device
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        fields = line.replace("\ufeff", "").split()
        if fields:
            out.append((lineno, fields))
    return out


def _video_name(token: str) -> str:
    """``Radio11.mp4`` -> ``Radio11`` (the extension is optional in the URL file)."""
    return token[:-4] if token.lower().endswith(".mp4") else token


def _clip_key(token: str) -> tuple[str, int]:
    """``Radio11_0.mp4`` -> ("Radio11", 0); ValueError when there is no ``_<index>``."""
    stem = _video_name(token)
    name, sep, index = stem.rpartition("_")
    if not sep or not name or not index.isdigit():
        raise ValueError(f"bad clip name {token!r} (want <video>_<k>.mp4)")
    return name, int(index)


def _parse_subset(folder: Path, subset: str, videos: dict[str, HdtfVideo], problems: list[str]) -> None:
    """Parse the five files of one subset (the time file must exist) into ``videos``."""
    time_file = folder / f"{subset}_annotion_time.txt"
    for lineno, fields in _records(time_file):
        where = f"{time_file}:{lineno}"
        name = _video_name(fields[0])
        if len(fields) < 2:
            problems.append(f"{where}: no interval for {fields[0]}")
            continue
        bad_name = clip_id_problem(name) or clip_id_problem(f"{subset}_{name}_{len(fields) - 2}")
        if bad_name is not None:  # it names the clips' files: a plain name only (never ../x)
            problems.append(f"{where}: video name {fields[0][:80]!r} {bad_name}")
            continue
        try:
            intervals = [parse_interval(tok) for tok in fields[1:]]
        except ValueError as exc:
            problems.append(f"{where}: {exc}")
            continue
        key = f"{subset}_{name}"
        if key in videos:
            problems.append(f"{where}: duplicate entry for {fields[0]} (first one kept)")
            continue
        videos[key] = HdtfVideo(subset=subset, name=name, intervals=intervals)

    def per_video(suffix: str, nfields: int, apply: Any) -> None:
        path = folder / f"{subset}_{suffix}.txt"
        if not path.is_file():
            return
        for lineno, fields in _records(path):
            where = f"{path}:{lineno}"
            if len(fields) != nfields:
                problems.append(f"{where}: expected {nfields} fields, got {len(fields)}")
                continue
            try:
                apply(fields)
            except (ValueError, KeyError) as exc:
                reason = exc.args[0] if isinstance(exc, KeyError) else str(exc)
                problems.append(f"{where}: {reason}")

    def lookup(name: str) -> HdtfVideo:
        video = videos.get(f"{subset}_{name}")
        if video is None:
            raise KeyError(f"{name} has no entry in {subset}_annotion_time.txt")
        return video

    def clip_of(token: str) -> tuple[HdtfVideo, int]:
        name, index = _clip_key(token)
        video = lookup(name)
        if index >= len(video.intervals):
            raise KeyError(f"{token}: {name} has only {len(video.intervals)} interval(s)")
        return video, index

    def set_crop(fields: list[str]) -> None:
        video, index = clip_of(fields[0])
        x, w, y, h = (int(v) for v in fields[1:])
        video.crops[index] = CropWH(x=x, w=w, y=y, h=h)

    def set_ratio(fields: list[str]) -> None:
        video, index = clip_of(fields[0])
        video.crop_ratios[index] = float(fields[1])

    def set_resolution(fields: list[str]) -> None:
        lookup(_video_name(fields[0])).resolution = int(fields[1])

    def set_url(fields: list[str]) -> None:
        video = videos.get(f"{subset}_{_video_name(fields[0])}")
        if video is not None:  # the URL list also names videos HDTF later discarded: not a problem
            video.url = fields[1]

    per_video("crop_wh", 5, set_crop)
    per_video("crop_ratio", 2, set_ratio)
    per_video("resolution", 2, set_resolution)
    per_video("video_url", 2, set_url)


def parse_annotations(folder: Path) -> HdtfAnnotations:
    """Parse every ``<xx>_*.txt`` of an HDTF annotation folder.

    Raises :class:`~hdtf3d.errors.HDTF3DError` (exit 2) when the folder is missing or holds no
    ``<xx>_annotion_time.txt`` for any subset; malformed lines only land in ``problems``.
    """
    if not folder.is_dir():
        raise HDTF3DError(folder, "HDTF annotation folder not found")
    videos: dict[str, HdtfVideo] = {}
    problems: list[str] = []
    present = [s for s in SUBSETS if (folder / f"{s}_annotion_time.txt").is_file()]
    if not present:
        names = ", ".join(f"{s}_annotion_time.txt" for s in SUBSETS)
        raise HDTF3DError(folder, f"no HDTF annotation file found (want one of {names})")
    for subset in present:
        _parse_subset(folder, subset, videos, problems)
    return HdtfAnnotations(videos=videos, problems=problems)


def hdtf_speaker(subset: str, name: str) -> str:
    """Speaker of an HDTF video, by the one rule of :func:`hdtf3d.shards.manifest.speaker_of`
    (``WDA``, ``AmyKlobuchar1`` -> ``WDA_AmyKlobuchar``: WDA/WRA names carry a take number)."""
    return speaker_of(f"{subset}_{name}")


def _clip_metadata(video: HdtfVideo, index: int, source: str) -> dict[str, Any]:
    """JSON-ready metadata of clip ``index`` of ``video``."""
    crop = video.crops.get(index)
    return {
        "subset": video.subset,
        "name": video.name,
        "index": index,
        "source": source,
        "interval_s": list(video.intervals[index]),
        "crop_wh": None if crop is None else [crop.x, crop.w, crop.y, crop.h],
        "crop_ratio": video.crop_ratios.get(index),
        "resolution": video.resolution,
        "url": video.url,
    }


def match_videos(annotations: HdtfAnnotations, files: Sequence[Path]) -> HdtfMatch:
    """Match the expanded input files against the annotations (rules in the module docstring)."""
    by_stem: dict[str, Path] = {}
    for path in files:
        by_stem.setdefault(path.stem, path)
    bare_owners: dict[str, list[str]] = {}
    for video in annotations.videos.values():
        bare_owners.setdefault(video.name, []).append(video.key)

    used: set[Path] = set()
    clips: list[HdtfClip] = []
    missing: list[str] = []
    problems: list[str] = []
    for video in annotations.videos.values():
        source = by_stem.get(video.key)
        bare = by_stem.get(video.name)
        if source is None and bare is not None:
            if len(bare_owners[video.name]) == 1:
                source = bare
            else:
                owners = ", ".join(bare_owners[video.name])
                msg = f"{bare}: ambiguous, annotated in several subsets ({owners}); not used"
                if msg not in problems:
                    problems.append(msg)
        speaker = hdtf_speaker(video.subset, video.name)
        found_any = False
        for index, (start, end) in enumerate(video.intervals):
            clip_id = f"{video.key}_{index}"
            if source is not None:
                clips.append(HdtfClip(clip_id, source, start, end, speaker,
                                      _clip_metadata(video, index, "interval")))
                used.add(source)
                found_any = True
                continue
            precut = by_stem.get(f"{video.key}_{index:03d}") or by_stem.get(clip_id)
            if precut is not None:
                clips.append(HdtfClip(clip_id, precut, None, None, speaker,
                                      _clip_metadata(video, index, "precut")))
                used.add(precut)
                found_any = True
        if not found_any:
            missing.append(video.key)
    clips.sort(key=lambda c: c.clip_id)
    unannotated = [p for p in files if p not in used]
    return HdtfMatch(clips=clips, missing=sorted(missing), unannotated=unannotated, problems=problems)

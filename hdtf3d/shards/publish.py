"""Publishing a clip into a dataset folder: stage, validate as a dataset folder, then move into place.

The clip is staged in its own hidden folder ``<out>/.incoming-<clip_id>/`` (a v2 layout: ``frames/``
shard, ``audio/`` wav). Its manifest entry is built from the staged files and held in memory, and the
per-clip checks of ``hdtf3d validate`` (:func:`hdtf3d.shards.validate.validate_clip`: audio vs frames,
checksums, footer facts vs the entry, every frame) must accept the clip with that entry, as the manifest
will hold it (strict JSON), and the entry must make a dataset card, before anything is moved into
``<out>``. The entry is handed to the caller (``after``), which writes the manifest and the card once per
published clip (``hdtf3d track``), or returns it as data (a ``dataset`` worker; its parent records it). So
a published clip always passes ``hdtf3d validate``, and nothing is written twice.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hdtf3d import interrupts
from hdtf3d.errors import HDTF3DError, ShardError
from hdtf3d.safe_paths import open_nofollow, real_dir_inside
from hdtf3d.shards.card import render_card, unusable_entry
from hdtf3d.shards.layout import (
    AUDIO_DIR,
    CARD_NAME,
    FRAMES_DIR,
    MANIFEST_NAME,
    STOP_MARKER_ENV,
    STOP_MARKER_NAME,
    ShardLayout,
    is_temp_name,
)
from hdtf3d.shards.manifest import LOCK_NAME, MANIFEST_VERSION, dump_manifest, entry_problems, manifest_entry
from hdtf3d.shards.validate import validate_clip
from hdtf3d.shards.writer import atomic_write_bytes, fsync_path

STAGING_PREFIX = ".incoming-"  #: per-clip staging folder ``<out>/.incoming-<clip_id>/`` (hidden)
#: ``after(clip_id, entry)``: the published clip's manifest entry (split null, speaker from the clip id)
PublishedHook = Callable[[str, dict[str, Any]], None]


def staging_dir(out_dir: Path, clip_id: str) -> Path:
    """The clip's own staging folder (one per clip, so parallel workers never share one)."""
    return out_dir / f"{STAGING_PREFIX}{clip_id}"


def _staged_files(root: Path, staging: Path) -> list[Path] | None:
    """What :func:`publish_clip` may have left in ``staging`` (files first, then its folders), or None
    when ``staging`` is not a real directory inside ``root`` (a symbolic link, a file) or holds anything
    else (a foreign file, a link where a folder should be): such a folder is never emptied."""
    if not real_dir_inside(root, staging):
        return None
    clip = staging.name[len(STAGING_PREFIX) :]
    own = {"": {MANIFEST_NAME, LOCK_NAME, CARD_NAME}, FRAMES_DIR: {f"{clip}.parquet"},
           AUDIO_DIR: {f"{clip}.wav"}}  # fmt: skip
    files: list[Path] = []
    folders: list[Path] = []
    for sub, names in own.items():
        folder = staging / sub if sub else staging
        if sub and not os.path.lexists(folder):
            continue
        if sub and not real_dir_inside(root, folder):
            return None
        for path in folder.iterdir():
            if not sub and path.name in (FRAMES_DIR, AUDIO_DIR):
                continue  # checked as a folder of its own
            if path.is_dir() and not path.is_symlink():
                return None
            if path.name not in names and not is_temp_name(path.name):
                return None
            files.append(path)  # unlink removes a link itself, never its target
        folders.append(folder)
    return files + folders[1:] + folders[:1]


def clear_staging(root: Path, staging: Path) -> list[Path]:
    """Delete what a killed earlier run left in the staging folder ``staging`` of the dataset folder
    ``root`` (only the files :func:`publish_clip` writes there, after checking that it is a real
    directory inside ``root``); returns what was removed. ShardError, with nothing removed, when it is a
    symbolic link, not a directory, or holds anything hdtf3d did not put there."""
    if not os.path.lexists(staging):
        return []
    plan = _staged_files(root, staging)
    if plan is None:
        raise ShardError(staging, "staging folder is a symbolic link, not a directory, or holds files "
                                  "hdtf3d did not write: nothing removed (remove it by hand)")  # fmt: skip
    for path in plan:
        if path.is_dir() and not path.is_symlink():
            path.rmdir()
        else:
            path.unlink(missing_ok=True)
    return plan


def _fresh_staging(out_dir: Path, clip_id: str) -> ShardLayout:
    """Create the clip's staging folder (a v2 layout), emptied of what a killed earlier run left there."""
    staging = staging_dir(out_dir, clip_id)
    clear_staging(out_dir, staging)
    stage = ShardLayout(staging, 2)
    for folder in (stage.frames_dir, stage.audio_dir):
        folder.mkdir(parents=True)
    return stage


def _remove_empty(*folders: Path) -> None:
    for folder in folders:
        with contextlib.suppress(OSError):  # only when empty: never remove anything else
            folder.rmdir()


def run_stopped() -> bool:
    """True in a ``dataset`` clip process whose run has been stopped: its parent wrote the stop marker
    (:data:`hdtf3d.shards.layout.STOP_MARKER_NAME`) named by ``$HDTF3D_STOP_MARKER``."""
    marker = os.environ.get(STOP_MARKER_ENV)
    return marker is not None and marker != "" and os.path.lexists(marker)


def checked_entry(stage: ShardLayout, clip_id: str, has_wav: bool, final_shard: Path) -> dict[str, Any]:
    """The staged clip's manifest entry as the manifest will hold it (through strict JSON), once the
    per-clip checks of ``hdtf3d validate`` accept the clip with it and it can make a dataset card;
    ShardError naming the first problem otherwise (``final_shard``: where the clip was to go)."""
    entry = manifest_entry(stage.shard(clip_id), stage.wav(clip_id) if has_wav else None, None)
    refused = "refusing to publish an invalid shard"
    unsafe = entry_problems(clip_id, entry)
    if unsafe:
        raise ShardError(final_shard, f"{refused}: {unsafe[0][0]}: {unsafe[0][1]}")
    try:
        doc = json.loads(dump_manifest({"schema_version": MANIFEST_VERSION, "clips": {clip_id: entry}}))
    except ValueError as exc:  # a value strict JSON cannot hold (NaN, inf)
        raise ShardError(final_shard, f"{refused}: manifest entry is not strict JSON: {exc}") from exc
    problem = unusable_entry(doc)
    if problem is not None:
        raise ShardError(final_shard, f"{refused}: it cannot make a dataset card: {problem}")
    render_card(doc)
    problems = validate_clip(stage, clip_id, doc["clips"][clip_id])
    if problems:
        raise ShardError(final_shard, f"{refused}: {problems[0]}")
    return dict(doc["clips"][clip_id])


def stop_marker_hooks(out_dir: Path) -> tuple[Callable[[], None], Callable[[], None]]:
    """(write, remove) the stop marker of the ``dataset`` run writing ``out_dir`` (never through a link):
    the parent writes it the moment it gets a signal (:func:`hdtf3d.interrupts.on_signal`), so its clip
    processes publish nothing more (:func:`run_stopped`), and removes it when the run is over."""
    marker = Path(out_dir) / STOP_MARKER_NAME

    def write() -> None:
        with contextlib.suppress(HDTF3DError, OSError):
            os.close(open_nofollow(marker, os.O_WRONLY | os.O_CREAT))

    return write, lambda: marker.unlink(missing_ok=True)


def publish_clip(
    out_dir: Path,
    clip_id: str,
    wav: bytes | None,
    write_shard: Callable[[Path], None],
    layout: ShardLayout | None = None,
    after: PublishedHook | None = None,
) -> dict[str, Any]:
    """Write a clip's wav + shard into its staging folder, check them (:func:`checked_entry`: the per-clip
    checks of ``hdtf3d validate`` with the manifest entry held in memory), then move them into the dataset
    folder ``out_dir`` (``audio/`` first, ``frames/`` last: a present shard means a complete clip); returns
    the checked manifest entry (split null, speaker from the clip id).

    An invalid result raises ShardError naming the first problem and leaves nothing in ``out_dir``
    (``out_dir`` and its ``frames/``/``audio/`` are removed again when this call created them). ``layout``
    overrides where the files go (default: the v2 layout of ``out_dir``; ``hdtf3d animate`` writes a lone
    shard and its wav side by side with ``ShardLayout(dir, 1)``). ``after(clip_id, entry)`` runs right
    after the renames, in the same block a signal cannot cut short: the ``track`` command writes the
    manifest and card there, once. Nothing here writes a manifest or a card. A SIGINT/SIGTERM before the
    renames (:mod:`hdtf3d.interrupts`) publishes nothing; the staging folder and every temp file are
    removed whatever happens.
    """
    target = layout or ShardLayout.for_writing(out_dir, create=False)
    final_shard, final_wav = target.shard(clip_id), target.wav(clip_id)
    created = [p for p in (out_dir, target.frames_dir, target.audio_dir) if not p.exists()]
    stage: ShardLayout | None = None
    published = False
    try:
        with interrupts.deferred():  # a signal now is raised once ``stage`` is set: the finally clears it
            try:
                stage = _fresh_staging(out_dir, clip_id)
            except OSError as exc:
                raise ShardError(out_dir, f"cannot create the staging folder: {exc.strerror or exc}") from exc
        shard, wav_path = stage.shard(clip_id), stage.wav(clip_id)
        if wav is not None:
            atomic_write_bytes(wav_path, wav)
        write_shard(shard)
        entry = checked_entry(stage, clip_id, wav is not None, final_shard)
        interrupts.check()  # nothing is published after Ctrl-C / SIGTERM
        with interrupts.deferred():  # the renames are not cut in half; a signal is raised after them
            if run_stopped():  # the dataset run this clip belongs to got a signal (its parent)
                raise interrupts.Interrupted(signal.SIGTERM)
            for folder in (target.frames_dir, target.audio_dir):
                folder.mkdir(parents=True, exist_ok=True)
            if wav is not None:
                os.replace(wav_path, final_wav)
                fsync_path(final_wav.parent)
            else:  # a re-tracked clip that has no audio now must not keep an older wav
                final_wav.unlink(missing_ok=True)
            os.replace(shard, final_shard)
            fsync_path(final_shard.parent)
            published = True
            if after is not None:  # e.g. the caller's manifest entry and card, in the same block
                after(clip_id, entry)
    except OSError as exc:
        raise ShardError(final_shard, f"cannot publish the clip: {exc.strerror or exc}") from exc
    finally:  # a signal arriving during the clean-up is raised after it, not in the middle of it
        with interrupts.deferred(), contextlib.suppress(ShardError, OSError):  # also temp files of writes
            if stage is not None:  # cut short (signal, full disk); foreign files are kept
                clear_staging(out_dir, stage.root)
            if not published:
                _remove_empty(*reversed(created))
    return entry

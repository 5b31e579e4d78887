"""Training windows from a dataset folder (``frames/<clip>.parquet``, ``audio/<clip>.wav``, manifest).

A window is T consecutive frames of one clip that all carry usable targets (``face_found`` or
``interpolated`` and finite expression and jaw). Per frame it holds the 16x80 log-mel window of the clip's
audio centred on the frame's timestamp, the targets psi (50) and jaw (3), the camera and the ground-truth
lip landmarks and face box (for the mouth-closure loss); per window the clip identity (beta from the shard
metadata ``identity.shape`` when present — the clip beta the stored geometry uses, landmark-fitted or the
encoders' median, and the only one in landmarks-only shards, whose per-frame ``shape`` column is null —
else the median of the ``shape`` column over face frames; neck and eye poses from a reference frame, the
first face frame where they are finite; albedo and light from the first face frame where those are
finite, NaN (not measured) when no frame has them: ``--encoders off``) and the one-hot style of the
clip's speaker.

Speaker = the manifest entry's ``speaker`` (recorded by ``hdtf3d dataset``), else
:func:`hdtf3d.shards.manifest.speaker_of` of the clip id (trailing ``_<digits>`` and WDA/WRA take
numbers dropped: ``WDA_AmyKlobuchar1_0`` -> ``WDA_AmyKlobuchar``). The style codes are the sorted
speakers of the train split (clips whose manifest split is null count as train).

Frame rate: with ``fps`` (the model's, 25) a clip at another rate (30 fps) is resampled onto the model's
grid (:mod:`hdtf3d.train.features`): targets, camera, landmarks and box interpolated linearly, a grid frame
usable when both neighbours are, the mel window taken at the grid time; ``fps=None`` keeps every clip's
own frames. ``mel_norm`` picks the audio features (``clip``: normalised per clip; ``none``: Wav2Lip's).
``align_audio`` cuts each clip's mel windows at its frame times plus its measured audio-video offset
(:mod:`hdtf3d.train.sync`; training and validation only, never evaluation).

Clips are decoded lazily: building the index reads each shard once (keeping only the flags); a window read
decodes its clip (parameters + audio features) into a small LRU cache of ``DataConfig.cache_clips`` clips,
and :func:`epoch_order` visits the clips in blocks of that size so the cache hits.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from hdtf3d.errors import ShardError
from hdtf3d.media.audio import load_audio
from hdtf3d.safe_paths import check_inside
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import load_manifest, speaker_of
from hdtf3d.shards.reader import read_shard
from hdtf3d.train.config import DataConfig
from hdtf3d.train.features import (
    clip_mel,
    model_grid,
    resample_flags,
    resample_rows,
    speed_grid,
    speed_ratio,
    speed_up,
)
from hdtf3d.train.geometry import all_lip_ids
from hdtf3d.train.lipsync import articulates, detected_articulation
from hdtf3d.train.sync import AudioShift, audio_shift

POSE_IDENTITY = ("pose_neck", "pose_eye_left", "pose_eye_right")  #: from the tracker (always measured)
APPEARANCE_IDENTITY = ("albedo", "light_sh")  #: from the encoders (null in landmarks-only shards)
IDENTITY_COLUMNS = APPEARANCE_IDENTITY + POSE_IDENTITY
CAMERA_COLUMNS = ("cam_rotation", "cam_translation", "focal_px", "principal_point_px")


@dataclass(frozen=True)
class ClipInfo:
    """One clip of the shard directory and its window start frames (W,)."""

    clip_id: str
    shard_path: Path
    wav_path: Path
    split: str
    speaker: str
    num_frames: int  #: frames on the model's time base (the grid when resampled)
    starts: np.ndarray
    grid: np.ndarray | None = None  #: (num_frames,) model-rate frame times when the clip is resampled
    speed: float = 1.0  #: speed perturbation (DataConfig.speeds): grid spaced speed / fps in clip time
    #: spread of the detected inner-lip opening (:func:`hdtf3d.train.lipsync.detected_articulation`)
    articulation: float | None = None

    @property
    def key(self) -> str:
        """The clip's cache key: its id, and its speed when perturbed."""
        return self.clip_id if self.speed == 1.0 else f"{self.clip_id}@{self.speed!r}"


def usable_frames(face_found: np.ndarray, interpolated: np.ndarray, expression: np.ndarray,
                  jaw: np.ndarray) -> np.ndarray:
    """(N,) flags, (N, 50), (N, 3) -> (N,) bool: frames with usable targets."""
    finite = np.isfinite(expression).all(1) & np.isfinite(jaw).all(1)
    return (face_found | interpolated) & finite


def window_starts(usable: np.ndarray, window: int, stride: int) -> np.ndarray:
    """usable (N,) bool -> (W,) start frames s (multiples of ``stride``) with usable[s:s+window] all true."""
    bad = np.concatenate([[0], np.cumsum(~usable)])
    starts = np.arange(0, max(0, len(usable) - window + 1), stride)
    return starts[bad[starts + window] - bad[starts] == 0]


def manifest_clips(
    shard_dir: Path, need_audio: bool = True
) -> tuple[list[tuple[str, Path, Path, str, str]], list[str]]:
    """((clip_id, shard, wav, split, speaker) per manifest clip sorted by id, skipped clip ids).

    A null split is train; the speaker is the entry's (recorded by `hdtf3d dataset`), else
    ``speaker_of(clip_id)``. With ``need_audio`` clips without audio (null ``wav_sha256``) are skipped
    and returned in the second list (every training window needs its audio features). ShardError for an
    unsafe manifest (:func:`hdtf3d.shards.manifest.load_manifest`) or a clip file that resolves outside
    the folder.
    """
    entries = load_manifest(shard_dir)["clips"]  # refuses keys and paths that are not plain names
    layout = ShardLayout.of(shard_dir)
    out, skipped = [], []
    for clip_id in sorted(entries):
        entry = entries[clip_id]
        if need_audio and entry.get("wav_sha256") is None:
            skipped.append(clip_id)
            continue
        shard, wav = layout.shard(clip_id), layout.wav(clip_id)
        for path in (shard, wav):  # never read through a symbolic link out of the folder
            check_inside(layout.root, path)
        speaker = entry.get("speaker") or speaker_of(clip_id)
        out.append((clip_id, shard, wav, entry.get("split") or "train", speaker))
    return out, skipped


def clip_identity(shard_metadata: dict, columns: dict[str, np.ndarray], face_found: np.ndarray,
                  where: Path) -> dict[str, np.ndarray]:
    """Identity inputs of a clip: shape (100,), albedo (50,), light_sh (27,), neck/eye poses (3,) float32.

    columns: the shard's ``shape`` (N, 100) and IDENTITY_COLUMNS arrays; face_found: (N,) bool.
    """
    meta_shape = (shard_metadata.get("identity") or {}).get("shape")
    if meta_shape is not None:
        shape = np.asarray(meta_shape, np.float32)
    else:
        rows = columns["shape"][face_found]
        rows = rows[np.isfinite(rows).all(1)]
        if not len(rows):
            raise ShardError(where, "no face frame with a finite shape to take the identity from")
        shape = np.median(rows, axis=0).astype(np.float32)
    out = {"shape": shape}
    for group in (POSE_IDENTITY, APPEARANCE_IDENTITY):
        ok = face_found.copy()
        for name in group:
            ok &= np.isfinite(columns[name].reshape(len(ok), -1)).all(1)
        if not ok.any() and group is POSE_IDENTITY:
            raise ShardError(where, "no face frame with finite neck and eye poses")
        ref = int(np.argmax(ok))
        for name in group:  # flat per column: light_sh (9, 3) -> (27,)
            value = columns[name][ref].astype(np.float32).reshape(-1)
            out[name] = value if ok.any() else np.full_like(value, np.nan)  # encoders off: not measured
    return out


class ShardWindows(Dataset):
    """Windows of T frames over the clips of one split (``train``, ``test`` or ``all``) of a shard directory.

    ``speakers`` fixes the style order (pass the checkpoint's list at evaluation); default: the sorted
    speakers of the train split (of every clip with ``split="all"``). ``speaker_filter`` (keep,
    speakers): only those speakers' clips (keep True) or every clip but theirs (False), e.g. validation
    speakers held out of training. A clip whose speaker is not in the list gets ``unknown_style`` (an
    error when None). ``lip_ids`` are the MediaPipe
    ids of the ground-truth lip landmarks returned per frame
    (default: all 40 lip ids; pass the face model's ``mouth_ids``, the ones its embedding holds).
    ``drop_still_mouth`` (training): clips whose face does not articulate (a closed mouth over a
    voice-over, :mod:`hdtf3d.train.lipsync`) are left out and listed in ``still_mouth_clips``: their audio
    is not the face's speech. Scoring keeps them (each clip's ``articulation`` says which they are).
    """

    def __init__(self, shard_dir: Path, split: str = "train", config: DataConfig | None = None,
                 speakers: list[str] | None = None, unknown_style: int | None = None,
                 lip_ids: np.ndarray | None = None, fps: float | None = None, mel_norm: str = "none",
                 speaker_filter: tuple[bool, frozenset[str]] | None = None,
                 align_audio: bool = False, drop_still_mouth: bool = False) -> None:
        self.shard_dir = Path(shard_dir)
        self.align_audio = align_audio
        self.shifts: dict[str, AudioShift] = {}  #: clip id -> its audio shift (align_audio; once decoded)
        self.config = config or DataConfig()
        self.fps, self.mel_norm = fps, mel_norm
        self.lip_ids = all_lip_ids() if lip_ids is None else np.asarray(lip_ids, np.int64)
        self._spreads: dict[str, float | None] = {}  #: clip id -> its articulation (ClipInfo.articulation)
        all_clips, self.skipped_no_audio = manifest_clips(self.shard_dir)
        if speaker_filter is not None:  # (keep, speakers): only those speakers' clips, or all but theirs
            keep, chosen = speaker_filter
            all_clips = [c for c in all_clips if (c[4] in chosen) == keep]
        given = speakers is not None
        if speakers is None:  # the style codes: the training speakers (every speaker with split "all")
            speakers = sorted({c[4] for c in all_clips if c[3] == "train" or split == "all"})
        self.speakers = list(speakers)
        self.unknown_style = unknown_style
        speeds = tuple(dict.fromkeys((1.0, *self.config.speeds)))  # the clip as it is, always, first
        for v in speeds:
            speed_ratio(v)  # ValueError for a speed the audio resampling cannot match exactly
        self.clips = [self._index(*c, speed=v) for c in all_clips if split == "all" or c[3] == split
                      for v in speeds]
        #: clips left out because their face does not articulate (``drop_still_mouth``: training)
        self.still_mouth_clips = sorted({c.clip_id for c in self.clips if not articulates(c.articulation)}
                                        if drop_still_mouth else set())
        if self.still_mouth_clips and not given and split in ("train", "all"):  # seen only there: no style
            talking = {c.speaker for c in self.clips if c.clip_id not in self.still_mouth_clips}
            self.speakers = [s for s in self.speakers if s in talking]
        self.clips = [c for c in self.clips if len(c.starts) and c.clip_id not in self.still_mouth_clips]
        if not self.clips:
            still = (f" ({len(self.still_mouth_clips)} left out: their face does not articulate)"
                     if self.still_mouth_clips else "")
            raise ShardError(self.shard_dir,
                             f"no '{split}' clip has {self.config.window} usable frames in a row{still}")
        counts = np.array([len(c.starts) for c in self.clips])
        self._offsets = np.concatenate([[0], np.cumsum(counts)])
        self._cache: OrderedDict[str, dict[str, np.ndarray]] = OrderedDict()

    def _index(self, clip_id: str, shard: Path, wav: Path, split: str, speaker: str,
               speed: float = 1.0) -> ClipInfo:
        s = read_shard(shard)
        usable = usable_frames(s.array("face_found"), s.array("interpolated"), s.array("expression"),
                               s.array("pose_jaw"))
        times = s.array("timestamp_s")
        grid = model_grid(times, self.fps) if speed == 1.0 else speed_grid(times, self.fps, speed)
        if grid is not None:
            usable = resample_flags(times, usable, grid)
        starts = window_starts(usable, self.config.window, self.config.stride)
        if clip_id not in self._spreads:  # once per clip, not per speed
            self._spreads[clip_id] = detected_articulation(s.array("landmarks_px"), s.array("det_box_xyxy"),
                                                           s.array("face_found"))
        spread = self._spreads[clip_id]
        return ClipInfo(clip_id, shard, wav, split, speaker, len(usable), starts, grid, speed, spread)

    def style_of(self, clip: ClipInfo) -> int:
        """Style index of a clip's speaker (``unknown_style`` for speakers not trained on)."""
        if clip.speaker in self.speakers:
            return self.speakers.index(clip.speaker)
        if self.unknown_style is None:
            raise ShardError(clip.shard_path, f"speaker '{clip.speaker}' has no style code (not in training)")
        return self.unknown_style

    def audio_shift_s(self, c: int) -> float:
        """Seconds added to clip ``c``'s frame times where its audio is read (0 unless ``align_audio``)."""
        if not self.align_audio:
            return 0.0
        self.clip_arrays(c)
        return self.shifts[self.clips[c].clip_id].shift_s

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """Window index -> (clip number, start frame)."""
        c = int(np.searchsorted(self._offsets, index, side="right") - 1)
        return c, int(self.clips[c].starts[index - self._offsets[c]])

    def clip_arrays(self, c: int) -> dict[str, np.ndarray]:
        """Decoded arrays of clip ``c`` (cached): mel (N, 16, 80), targets, camera, lips_px, face_box,
        identity."""
        clip = self.clips[c]
        if clip.key in self._cache:
            self._cache.move_to_end(clip.key)
            return self._cache[clip.key]
        s = read_shard(clip.shard_path)
        audio = load_audio(clip.wav_path)
        if audio is None:
            raise ShardError(clip.wav_path, "wav file has no audio samples")
        cols = {name: s.array(name) for name in ("shape", *IDENTITY_COLUMNS)}
        face_found = s.array("face_found")
        identity = clip_identity(s.metadata, cols, face_found, clip.shard_path)
        times = s.array("timestamp_s")
        arrays: dict[str, np.ndarray] = {
            "timestamp_s": times,
            "expression": s.array("expression").astype(np.float32),
            "pose_jaw": s.array("pose_jaw").astype(np.float32),
            "image_size": s.array("image_size").astype(np.float32),
            "lips_px": s.array("landmarks_px")[:, self.lip_ids].astype(np.float32),
            "face_box": s.array("det_box_xyxy").astype(np.float32),
        }
        for name in CAMERA_COLUMNS:
            arrays[name] = s.array(name).astype(np.float32)
        if clip.grid is not None:  # onto the model's frame rate
            arrays = {k: resample_rows(times, v, clip.grid) for k, v in arrays.items()}
            face_found = resample_flags(times, face_found, clip.grid)
        if self.align_audio and clip.clip_id not in self.shifts:
            self.shifts[clip.clip_id] = audio_shift(s, audio)
        shift = self.shifts[clip.clip_id].shift_s if self.align_audio else 0.0
        mel_times = (arrays["timestamp_s"] + shift) / clip.speed  # sped-up audio: time divided by the speed
        arrays["mel"] = clip_mel(speed_up(audio.samples, clip.speed), audio.sample_rate, mel_times,
                                 self.mel_norm)
        cam_ok = np.ones(clip.num_frames, bool)
        for name in (*CAMERA_COLUMNS, "lips_px", "face_box"):
            cam_ok &= np.isfinite(arrays[name].reshape(clip.num_frames, -1)).all(1)
        box = arrays["face_box"]
        cam_ok &= np.nan_to_num(np.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1])) > 0
        arrays["lip_mask"] = face_found & cam_ok
        arrays.update({f"id_{k}": v for k, v in identity.items()})
        self._cache[clip.key] = arrays
        while len(self._cache) > self.config.cache_clips:
            self._cache.popitem(last=False)
        return arrays

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        c, start = self.locate(index)
        a = self.clip_arrays(c)
        sl = slice(start, start + self.config.window)
        item = {k[3:] if k.startswith("id_") else k: torch.from_numpy(np.ascontiguousarray(
            v if k.startswith("id_") else v[sl])) for k, v in a.items() if k != "timestamp_s"}
        item["style"] = torch.tensor(self.style_of(self.clips[c]), dtype=torch.int64)
        return item


@functools.lru_cache(maxsize=4)
def epoch_order(dataset: ShardWindows, seed: int, epoch: int) -> np.ndarray:
    """A deterministic permutation of the dataset's windows for one epoch (about W,).

    Clips are shuffled, then grouped into blocks of ``cache_clips`` clips; the windows of a block are
    shuffled among themselves, so a block is decoded once per epoch. ``DataConfig.balance`` picks the
    windows (:func:`_clip_windows`).
    """
    rng = np.random.default_rng([seed, epoch])
    clip_order = rng.permutation(len(dataset.clips))
    block = max(1, dataset.config.cache_clips)
    windows = _clip_windows(dataset, rng)
    out = []
    for b in range(0, len(clip_order), block):
        idx = np.concatenate([windows[c] for c in clip_order[b:b + block]])
        out.append(rng.permutation(idx))
    return np.concatenate(out)


def _clip_windows(dataset: ShardWindows, rng: np.random.Generator) -> list[np.ndarray]:
    """Per clip, the window indices one epoch visits: all of them (``balance = "window"``), or, with
    ``"speaker"``, W / S draws per speaker (W windows, S speakers; with replacement, spread over the
    speaker's clips by their window counts), so that every speaker weighs alike whatever its minutes."""
    ranges = [np.arange(dataset._offsets[c], dataset._offsets[c + 1]) for c in range(len(dataset.clips))]
    if dataset.config.balance == "window":
        return ranges
    if dataset.config.balance != "speaker":
        raise ValueError(f"balance must be 'window' or 'speaker', not {dataset.config.balance!r}")
    speakers = sorted({c.speaker for c in dataset.clips})
    per_speaker = max(1, len(dataset) // len(speakers))
    out: list[np.ndarray] = [np.zeros(0, np.int64)] * len(ranges)
    for name in speakers:
        mine = [c for c, clip in enumerate(dataset.clips) if clip.speaker == name]
        pool = np.concatenate([ranges[c] for c in mine])
        drawn = np.sort(rng.choice(pool, per_speaker, replace=True))
        for c in mine:
            out[c] = drawn[(drawn >= dataset._offsets[c]) & (drawn < dataset._offsets[c + 1])]
    return out


def step_indices(dataset: ShardWindows, seed: int, step: int, batch_size: int) -> np.ndarray:
    """Window indices of optimiser step ``step`` (B,): a pure function of (seed, step), so resume is exact."""
    n = len(epoch_order(dataset, seed, 0))  # the epoch length (W, or S * (W // S) when balanced by speaker)
    pos = np.arange(step * batch_size, (step + 1) * batch_size)
    epochs, rows = np.divmod(pos, n)
    orders = {int(e): epoch_order(dataset, seed, int(e)) for e in np.unique(epochs)}
    return np.array([orders[int(e)][r] for e, r in zip(epochs, rows, strict=True)])

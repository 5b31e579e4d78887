"""Where the files of a dataset folder live: the one place that knows the layout.

Version 2 (written by every command)::

    DIR/frames/<clip>.parquet   one shard per clip (schema frame.v2)
    DIR/audio/<clip>.wav        16 kHz mono PCM, when the clip has audio
    DIR/_manifest.json          one entry per clip (see hdtf3d.shards.manifest)
    DIR/README.md               generated dataset card (HF ``configs``/``data_files`` per split)
    DIR/_*, DIR/.*              bookkeeping (failures, journal, locks, staging): ignored by readers

Version 1 (read only; ``hdtf3d migrate`` converts it) kept everything flat in ``DIR``. Every module finds
shard and wav paths through :class:`ShardLayout`, never by joining ``<dir>/<clip>.parquet`` itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hdtf3d.errors import HDTF3DError, ShardError

FRAMES_DIR = "frames"
AUDIO_DIR = "audio"
MANIFEST_NAME = "_manifest.json"
CARD_NAME = "README.md"
FAILURES_NAME = "_failures.jsonl"
SHARD_SUFFIX = ".parquet"
WAV_SUFFIX = ".wav"
TEMP_MARKER = ".tmp-"  # temp files are ".<final name>.tmp-<pid>-<token>" (see hdtf3d.shards.writer)
#: written by a ``dataset`` run that got Ctrl-C / SIGTERM: its clip processes (Ray's included, which the
#: parent cannot signal) then publish nothing more; a temp name, so the next run's clean-up removes it
STOP_MARKER_NAME = ".dataset-stopped.tmp-signal"
#: environment variable naming the stop marker in a ``dataset`` clip process (hdtf3d.shards.publish)
STOP_MARKER_ENV = "HDTF3D_STOP_MARKER"
LAYOUT_VERSIONS = (1, 2)


def is_temp_name(name: str) -> bool:
    """True for names of temp files of atomic writes (leftovers of interrupted writes)."""
    return name.startswith(".") and TEMP_MARKER in name


@dataclass(frozen=True)
class ShardLayout:
    """Paths of one dataset folder.

    Attributes:
        root: the dataset folder ``DIR``.
        version: 2 (``frames/`` + ``audio/``) or 1 (flat, read only).
    """

    root: Path
    version: int = 2

    def __post_init__(self) -> None:
        if self.version not in LAYOUT_VERSIONS:
            raise ShardError(self.root, f"unknown dataset layout version {self.version}")
        object.__setattr__(self, "root", Path(self.root))

    @classmethod
    def of(cls, root: Path) -> ShardLayout:
        """The layout of an existing folder (v1 when it has a v1 manifest or top-level shards), else v2."""
        root = Path(root)
        manifest = root / MANIFEST_NAME
        if manifest.is_file():
            from hdtf3d.bounded_json import read_json

            try:  # untrusted: bounded, no link/FIFO/device (load_manifest reports why it is unusable)
                doc = read_json(manifest, what="manifest")
                version = doc.get("schema_version") if isinstance(doc, dict) else None
            except (OSError, HDTF3DError):
                version = None
            if version == 1:
                return cls(root, 1)
            if version == 2:
                return cls(root, 2)
        if not (root / FRAMES_DIR).is_dir() and root.is_dir() and any(root.glob(f"*{SHARD_SUFFIX}")):
            return cls(root, 1)
        return cls(root, 2)

    @classmethod
    def for_writing(cls, root: Path, create: bool = True) -> ShardLayout:
        """The v2 layout of ``root`` (its folders created unless ``create`` is false); ShardError for a
        version-1 folder (convert it with ``hdtf3d migrate``)."""
        layout = cls.of(root)
        if layout.version != 2:
            raise ShardError(
                root, f"a version-1 (flat) dataset folder: convert it with `hdtf3d migrate {root} -o NEW_DIR`"
            )
        for folder in (layout.frames_dir, layout.audio_dir):  # never write through a link out of root
            if folder.is_symlink() or (folder.exists() and not folder.is_dir()):
                raise ShardError(folder, "is a symbolic link or not a directory: not writing through it")
        if create:
            layout.frames_dir.mkdir(parents=True, exist_ok=True)
            layout.audio_dir.mkdir(parents=True, exist_ok=True)
        return layout

    @property
    def frames_dir(self) -> Path:
        return self.root / FRAMES_DIR if self.version == 2 else self.root

    @property
    def audio_dir(self) -> Path:
        return self.root / AUDIO_DIR if self.version == 2 else self.root

    @property
    def manifest(self) -> Path:
        return self.root / MANIFEST_NAME

    @property
    def card(self) -> Path:
        return self.root / CARD_NAME

    @property
    def failures(self) -> Path:
        return self.root / FAILURES_NAME

    def shard(self, clip_id: str) -> Path:
        """``DIR/frames/<clip>.parquet`` (v1: ``DIR/<clip>.parquet``)."""
        return self.frames_dir / f"{clip_id}{SHARD_SUFFIX}"

    def wav(self, clip_id: str) -> Path:
        """``DIR/audio/<clip>.wav`` (v1: ``DIR/<clip>.wav``)."""
        return self.audio_dir / f"{clip_id}{WAV_SUFFIX}"

    def relative(self, path: Path) -> str:
        """``path`` relative to the root, with ``/`` (as written in the manifest, card and problems)."""
        return Path(path).relative_to(self.root).as_posix()

    def _files(self, folder: Path, suffix: str) -> list[Path]:
        from hdtf3d.safe_paths import check_inside

        found = sorted(p for p in folder.glob(f"*{suffix}") if p.is_file() and not is_temp_name(p.name))
        return [check_inside(self.root, p) for p in found]  # never read through a link out of the folder

    def shards(self) -> list[Path]:
        """The clips' shard files, sorted (temp files of interrupted writes excluded); ShardError for one
        that resolves outside the folder (a symbolic link out of it, or through a linked ``frames/``)."""
        return self._files(self.frames_dir, SHARD_SUFFIX)

    def wavs(self) -> list[Path]:
        """The clips' wav files, sorted (temp files excluded); ShardError as for :meth:`shards`."""
        return self._files(self.audio_dir, WAV_SUFFIX)

    def clip_ids(self) -> list[str]:
        """Stems of the shard files."""
        return [p.stem for p in self.shards()]


def shard_paths(directory: Path, clip_id: str) -> tuple[Path, Path]:
    """``(shard, wav)`` of ``clip_id`` in the dataset folder ``directory`` (whichever layout it has)."""
    layout = ShardLayout.of(directory)
    return layout.shard(clip_id), layout.wav(clip_id)


def layout_of_shard(shard: Path) -> ShardLayout:
    """The layout a shard file sits in: ``ROOT/frames/x.parquet`` is v2 with root ``ROOT``, else v1 flat."""
    shard = Path(shard)
    if shard.parent.name == FRAMES_DIR:
        return ShardLayout(shard.parent.parent, 2)
    return ShardLayout(shard.parent, 1)


def wav_for_shard(shard: Path) -> Path:
    """The wav path that belongs to a shard file (``DIR/frames/x.parquet`` -> ``DIR/audio/x.wav``)."""
    return layout_of_shard(shard).wav(Path(shard).stem)

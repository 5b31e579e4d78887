"""Which model files a run uses: per-asset resolution over a search path, with sha256 verification.

Search path, first match wins per asset (``AssetSet.describe()`` says where each came from):

1. ``--assets DIR`` (CLI option / ``resolve_assets(assets_dir)``)
2. ``$HDTF3D_ASSETS``
3. the user cache dir, ``$XDG_CACHE_HOME/hdtf3d/assets`` (default ``~/.cache/hdtf3d/assets``), where
   ``hdtf3d assets install-flame`` and ``export-emoca`` put real models
4. the bundled demo assets, ``hdtf3d/assets/demo``

Every directory holds a ``manifest.json``::

    {"format": "hdtf3d-assets/1",
     "assets": {"<asset id>": {"file": "relative/path", "sha256": "<hex>", "demo": false,
                               "licence": "...", "description": "...", "fix": "<command that rebuilds it>"}}}

An entry may give ``"sha256_in": "sub/manifest.json"`` instead of ``sha256``: its checksum is recorded,
at build time, in that generated manifest (the demo encoders: ~100 MB each, rebuilt by ``make setup``
rather than committed). Grouped assets (FLAME model + its landmark embedding; the two encoders) always
resolve from one directory, so a real model is never mixed with a demo embedding.
Verified checksums are cached by (size, mtime) in ``<cache>/hdtf3d/verified.json``.

A manifest is untrusted input (an asset folder may be downloaded): it is read bounded
(:mod:`hdtf3d.bounded_json`), and every ``file``/``sha256_in`` must be a plain relative name
(:func:`hdtf3d.safe_paths.name_problem`: never ``../x``, ``/x`` or ``C:\\x``); a linked asset file is
followed (its sha256 is what is trusted).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdtf3d.checksums import sha256_file  # re-exported
from hdtf3d.errors import AssetError, HDTF3DError
from hdtf3d.safe_paths import check_name

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "hdtf3d-assets/1"
ENV_VAR = "HDTF3D_ASSETS"
BUNDLED_DIR = Path(__file__).resolve().parent / "demo"
ASSET_IDS = (
    "face_model",
    "mediapipe_embedding",
    "encoder_coarse",
    "encoder_expression",
    "face_detector_full",
    "face_detector_short",
    "face_mesh",
    "iris",
)
GROUPS = (("face_model", "mediapipe_embedding"), ("encoder_coarse", "encoder_expression"))
_FLAME_FIX = "hdtf3d assets install-flame FLAME.pkl --embedding mediapipe_landmark_embedding.npz"
_EMOCA_FIX = "hdtf3d assets export-emoca EMOCA.ckpt -o ~/.cache/hdtf3d/assets"
DEFAULT_FIX = {
    "face_model": _FLAME_FIX,
    "mediapipe_embedding": _FLAME_FIX,
    "encoder_coarse": _EMOCA_FIX,
    "encoder_expression": _EMOCA_FIX,
}
BUNDLED_FIX = "hdtf3d assets build-demo"


USER_CACHE_TEXT = "$XDG_CACHE_HOME/hdtf3d, default ~/.cache/hdtf3d"  #: cache_root() in words (help texts)


def cache_root() -> Path:
    """``$XDG_CACHE_HOME/hdtf3d`` or ``~/.cache/hdtf3d``; HDTF3DError (one line, the fix named) when
    neither is known: XDG_CACHE_HOME and HOME unset and no passwd entry for this user (a container run
    with an arbitrary ``--user``)."""
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except (RuntimeError, KeyError):  # Path.home(): HOME unset and pwd has no entry for the uid
            raise HDTF3DError("$HOME", "no home directory for the user cache (HOME unset and no passwd "
                                       "entry for this user): set XDG_CACHE_HOME or HOME") from None
    return Path(base) / "hdtf3d"


def user_assets_dir() -> Path:
    """Where installed real assets live (third in the search path)."""
    return cache_root() / "assets"


def search_path(assets_dir: Path | None = None) -> list[tuple[str, Path]]:
    """(source label, directory) in resolution order; optional dirs are skipped when absent."""
    entries: list[tuple[str, Path]] = []
    if assets_dir is not None:
        entries.append(("--assets", Path(assets_dir)))
    if os.environ.get(ENV_VAR):
        entries.append((f"${ENV_VAR}", Path(os.environ[ENV_VAR])))
    if (user_assets_dir() / MANIFEST_NAME).is_file():
        entries.append(("user cache", user_assets_dir()))
    entries.append(("bundled demo", BUNDLED_DIR))
    return entries


def _read_json(path: Path) -> dict[str, Any]:
    """An asset manifest, read as untrusted input: a regular file (links followed: asset folders may be
    linked in; never a FIFO or device) of bounded size and nesting, strict JSON."""
    from hdtf3d.bounded_json import MAX_ASSET_MANIFEST_BYTES, read_json

    try:
        data = read_json(path, MAX_ASSET_MANIFEST_BYTES, AssetError, follow_symlinks=True, what="JSON")
    except FileNotFoundError as exc:
        raise AssetError(path, f"unreadable asset manifest ({exc.strerror})") from exc
    except AssetError as exc:
        raise AssetError(path, f"unreadable asset manifest ({exc.reason})") from exc
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        raise AssetError(path, f"not an hdtf3d asset manifest (expected format '{MANIFEST_FORMAT}')")
    return data


def read_manifest(directory: Path) -> dict[str, dict[str, Any]]:
    """Asset id -> entry of ``<directory>/manifest.json`` (``sha256_in`` resolved; None when unbuilt)."""
    path = Path(directory) / MANIFEST_NAME
    if not path.is_file() and os.path.lexists(path):
        raise AssetError(path, "is not a regular file (a FIFO, device, directory or dangling link)")
    if not path.is_file():
        raise AssetError(path, f"no asset manifest here; fix: point --assets/${ENV_VAR} at a folder with one")
    assets = _assets_of(_read_json(path), path)
    for asset_id, entry in assets.items():
        if not isinstance(entry, dict) or not isinstance(entry.get("file"), str):
            raise AssetError(path, f"entry '{asset_id[:80]}' has no 'file'")
        check_name(entry["file"], path, f"entry '{asset_id[:80]}': file", error=AssetError)  # inside DIR
        if "sha256_in" in entry:
            if not isinstance(entry["sha256_in"], str):
                raise AssetError(path, f"entry '{asset_id[:80]}': 'sha256_in' must be a file name")
            check_name(entry["sha256_in"], path, f"entry '{asset_id[:80]}': sha256_in", error=AssetError)
            generated = Path(directory) / entry["sha256_in"]
            sub = _assets_of(_read_json(generated), generated) if generated.is_file() else {}
            recorded = sub.get(asset_id)
            entry["sha256"] = recorded.get("sha256") if isinstance(recorded, dict) else None
    return dict(assets)


def _assets_of(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """The manifest's ``assets`` object (asset id -> entry); AssetError when it is anything else."""
    assets = data.get("assets", {})
    if not isinstance(assets, dict):
        kind = type(assets).__name__
        raise AssetError(path, f"'assets' must be an object mapping asset ids to entries, not a {kind}")
    return assets


def write_manifest(directory: Path, entries: dict[str, dict[str, Any]], **extra: Any) -> Path:
    """Merge ``entries`` (and top-level ``extra`` keys) into ``<directory>/manifest.json``, atomically."""
    path = Path(directory) / MANIFEST_NAME
    data: dict[str, Any] = _read_json(path) if path.is_file() else {"format": MANIFEST_FORMAT}
    data["assets"] = {**data.get("assets", {}), **entries}
    data.update(extra)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path


@dataclass(frozen=True)
class AssetEntry:
    """One resolved asset: where it is, what it should hash to, and what it is."""

    asset_id: str
    path: Path
    sha256: str | None  #: None: recorded nowhere yet (an unbuilt generated asset)
    demo: bool
    licence: str
    description: str
    source: str  #: search-path label: --assets, $HDTF3D_ASSETS, user cache, bundled demo
    fix: str  #: the one command that (re)creates it
    warning: str = ""  #: why results made with it are doubtful (e.g. FLAME 2023 with EMOCA), else ""


class _VerifyCache:
    """(size, mtime_ns) -> sha256 memo so a run does not hash 200 MB of encoders every time."""

    def __init__(self) -> None:
        self.path = cache_root() / "verified.json"
        try:
            self.data: dict[str, list[Any]] = json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError):
            self.data = {}

    def sha256(self, file: Path) -> str:
        stat = file.stat()
        key = str(file.resolve())
        hit = self.data.get(key)
        if hit and hit[0] == stat.st_size and hit[1] == stat.st_mtime_ns:
            return str(hit[2])
        digest = sha256_file(file)
        self.data[key] = [stat.st_size, stat.st_mtime_ns, digest]
        try:  # the memo is an optimisation: an unwritable cache dir only costs re-hashing
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_name(f"verified.{os.getpid()}.tmp")
            tmp.write_text(json.dumps(self.data))
            os.replace(tmp, self.path)
        except OSError:
            pass
        return digest


@dataclass
class AssetSet:
    """The assets one run uses. ``path(id)`` verifies (cached) and returns the file."""

    entries: dict[str, AssetEntry]
    problems: dict[str, str] = field(default_factory=dict)  #: id -> why it cannot resolve
    _verified: set[str] = field(default_factory=set, repr=False)

    @property
    def any_demo(self) -> bool:
        """True when any resolved asset is a demo (not meaningful) asset."""
        return any(entry.demo for entry in self.entries.values())

    def entry(self, asset_id: str) -> AssetEntry:
        """The entry of ``asset_id`` or AssetError with the fix."""
        if asset_id in self.problems:
            raise AssetError(None, self.problems[asset_id])
        if asset_id not in self.entries:
            fix = DEFAULT_FIX.get(asset_id, BUNDLED_FIX)
            raise AssetError(None, f"asset '{asset_id}' is in no manifest of the search path; fix: {fix}")
        return self.entries[asset_id]

    def verify(self, asset_id: str, cache: _VerifyCache | None = None) -> AssetEntry:
        """Check existence and sha256 of one asset; AssetError ``<file>: <reason>; fix: <command>``."""
        entry = self.entry(asset_id)
        if asset_id in self._verified:
            return entry
        if not entry.path.is_file():
            raise AssetError(entry.path, f"asset '{asset_id}' is missing; fix: {entry.fix}")
        if entry.sha256 is None:
            raise AssetError(entry.path, f"asset '{asset_id}' has no recorded sha256; fix: {entry.fix}")
        actual = (cache or _VerifyCache()).sha256(entry.path)
        if actual != entry.sha256:
            raise AssetError(
                entry.path,
                f"asset '{asset_id}' is corrupt (sha256 {actual[:12]}, manifest {entry.sha256[:12]}); "
                f"fix: {entry.fix}",
            )
        self._verified.add(asset_id)
        return entry

    def path(self, asset_id: str) -> Path:
        """Verified path of ``asset_id`` (one of ASSET_IDS)."""
        return self.verify(asset_id).path

    def check(self) -> dict[str, str | None]:
        """Every required asset id -> None when usable, else the one-line problem."""
        cache = _VerifyCache()
        result: dict[str, str | None] = {}
        for asset_id in ASSET_IDS:
            try:
                self.verify(asset_id, cache)
                result[asset_id] = None
            except AssetError as err:
                result[asset_id] = str(err)
        return result

    @property
    def warnings(self) -> list[str]:
        """``<file>: warning: <why>`` for every asset whose entry carries a warning."""
        return [f"{e.path}: warning: {e.warning}" for _, e in sorted(self.entries.items()) if e.warning]

    def describe(self) -> dict[str, dict[str, Any]]:
        """Per asset id: file, sha256, demo, source, licence, description (for shard metadata and CLI)."""
        return {
            asset_id: {
                "file": str(entry.path),
                "sha256": entry.sha256,
                "demo": entry.demo,
                "source": entry.source,
                "licence": entry.licence,
                "description": entry.description,
                **({"warning": entry.warning} if entry.warning else {}),
            }
            for asset_id, entry in sorted(self.entries.items())
        }


def resolve_assets(assets_dir: Path | None = None) -> AssetSet:
    """Resolve every asset id over the search path (nothing is hashed until ``path``/``check``)."""
    manifests = [(label, d, read_manifest(d)) for label, d in search_path(assets_dir)]
    group_of = {member: group for group in GROUPS for member in group}
    entries: dict[str, AssetEntry] = {}
    problems: dict[str, str] = {}
    for label, directory, manifest in reversed(manifests):  # earlier dirs override later ones
        for asset_id, raw in manifest.items():
            group = group_of.get(asset_id, (asset_id,))
            absent = [member for member in group if member not in manifest]
            for member in group:
                if absent:
                    problems[member] = (
                        f"{directory / MANIFEST_NAME}: lists {asset_id} but not {', '.join(absent)} "
                        f"(they must come from one folder); fix: {DEFAULT_FIX.get(member, BUNDLED_FIX)}"
                    )
                else:
                    problems.pop(member, None)
            default = BUNDLED_FIX if label == "bundled demo" else DEFAULT_FIX.get(asset_id, BUNDLED_FIX)
            fix = raw.get("fix") or default
            entries[asset_id] = AssetEntry(
                asset_id=asset_id,
                path=(directory / raw["file"]).resolve(),
                sha256=raw.get("sha256"),
                demo=bool(raw.get("demo", False)),
                licence=str(raw.get("licence", "")),
                description=str(raw.get("description", "")),
                source=label,
                fix=str(fix),
                warning=str(raw.get("warning") or ""),
            )
    return AssetSet(entries, problems)

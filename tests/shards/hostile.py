"""Hostile names and folders for the untrusted-input tests, generated (never stored).

:func:`hostile_names` builds names by rule families, with a seed: each family (``..`` anywhere,
absolute paths, Windows drives and separators, NUL and control bytes, very long names, Unicode that
normalises into separators or dots, invisible characters, dots-only and empty components) yields a
fresh variant per seed, so a rerun with another ``HDTF3D_HOSTILE_SEED`` tries files built the same ways
but not the same files. :class:`Outside` snapshots everything outside the folders a command may write
and plants secrets that must never show up in what a command prints or writes.
"""

from __future__ import annotations

import hashlib
import os
import random
import string
from dataclasses import dataclass
from pathlib import Path

SEEDS = [int(s) for s in os.environ.get("HDTF3D_HOSTILE_SEED", "0,1").split(",")]


def _word(rng: random.Random) -> str:
    return "".join(rng.choice(string.ascii_letters + string.digits + "_-") for _ in range(rng.randint(1, 8)))


def hostile_names(seed: int, outside: Path) -> dict[str, str]:
    """Family -> one hostile name (a clip id, an entry path, a footer clip id) for ``seed``; ``outside``:
    an existing folder outside the dataset folder (absolute names point into it)."""
    rng = random.Random(seed)
    w = lambda: _word(rng)  # noqa: E731
    ups = "/".join([".."] * rng.randint(1, 6))
    return {
        "dotdot_prefix": f"{ups}/{outside.name}/{w()}",
        "dotdot_middle": "/".join(["frames", *[".."] * rng.randint(2, 5), w()]),
        "dotdot_tail": f"{w()}/..",
        "dotdot_alone": "..",
        "dot_component": f"{w()}/./{w()}",
        "absolute": str(outside / w()),
        "absolute_root": "/" + "/".join(w() for _ in range(rng.randint(1, 3))),
        "windows_drive_backslash": f"{rng.choice('CDZcdz')}:\\{w()}\\{w()}",
        "windows_drive_relative": f"{rng.choice('CDZ')}:{w()}",
        "backslash_dotdot": "\\".join([".."] * rng.randint(1, 4) + [w()]),
        "unc": f"\\\\{w()}\\{w()}",
        "nul_byte": f"{w()}\x00{w()}",
        "newline": f"{w()}\n{w()}",
        "escape_sequence": f"{w()}\x1b[31m{w()}",
        "long_component": "x" * rng.randint(256, 600),
        "long_total": "/".join("y" * 200 for _ in range(rng.randint(6, 12))),
        "fullwidth_solidus": f"\uff0e\uff0e\uff0f{w()}",
        "one_dot_leader_pair": f"\u2025/{w()}",
        "fullwidth_backslash": f"{w()}\uff3c{w()}",
        "bidi_override": f"{w()}\u202e{w()}",
        "zero_width": f"{w()}\u200b{w()}",
        "dots_only": "." * rng.randint(3, 9),
        "dots_and_spaces": rng.choice([".. ", " ..", ". .", "...  "]),
        "empty_component": f"{w()}//{w()}",
        "trailing_slash": f"{w()}/",
        "leading_space": f" {w()}",
        "empty": "",
    }


NON_STRINGS: list[object] = [5, 1.5, True, None, [], {}, ["frames/a.parquet"], {"path": "x"}]


@dataclass
class Outside:
    """Files outside the folders a command may touch, to prove nothing there is read, written or deleted.

    ``secret`` is written into every planted file: it must never appear in a command's output or in
    any file inside the dataset/report folders.
    """

    root: Path  #: the test's tmp_path
    folder: Path  #: tmp_path / "OUTSIDE": the planted files
    secret: str
    excluded: tuple[Path, ...] = ()  #: folders the command may write (dataset folder, report folder)

    @classmethod
    def plant(cls, root: Path, seed: int = 0, excluded: tuple[Path, ...] = ()) -> Outside:
        folder = root / "OUTSIDE"
        folder.mkdir(exist_ok=True)
        secret = f"SECRET-{hashlib.sha256(str(seed).encode()).hexdigest()[:16]}"
        for name in ("evil.parquet", "evil.wav", "canary.txt", "_manifest.json", "README.md"):
            (folder / name).write_text(f"{secret}\n")
        (folder / "sub").mkdir(exist_ok=True)
        (folder / "sub" / "deep.txt").write_text(secret)
        return cls(root, folder, secret, excluded)

    def snapshot(self) -> dict[str, tuple[str, int, int, str]]:
        """relative path -> (kind, size, mtime_ns, sha256) of everything under ``root`` outside
        ``excluded`` (links are recorded, never followed)."""
        out: dict[str, tuple[str, int, int, str]] = {}
        excluded = {os.path.abspath(p) for p in self.excluded}
        for dirpath, dirnames, filenames in os.walk(self.root, followlinks=False):
            dirnames[:] = [d for d in dirnames if os.path.abspath(os.path.join(dirpath, d)) not in excluded]
            for name in [*filenames, *dirnames]:
                path = os.path.join(dirpath, name)
                st = os.lstat(path)
                kind = "link" if os.path.islink(path) else "dir" if os.path.isdir(path) else "file"
                digest = ""
                if kind == "file" and os.path.isfile(path) and st.st_size < (1 << 20):
                    with open(path, "rb") as f:
                        digest = hashlib.sha256(f.read()).hexdigest()
                regular = kind == "file"
                out[os.path.relpath(path, self.root)] = (
                    kind, st.st_size if regular else 0, st.st_mtime_ns if regular else 0, digest
                )
        return out

    def leaked_into(self, *folders: Path) -> list[str]:
        """Files under ``folders`` (links not followed) whose bytes contain the secret."""
        hits = []
        for folder in folders:
            for dirpath, _dirs, files in os.walk(folder, followlinks=False):
                for name in files:
                    path = Path(dirpath) / name
                    if path.is_symlink() or not path.is_file():
                        continue
                    if self.secret.encode() in path.read_bytes():
                        hits.append(str(path))
        return hits

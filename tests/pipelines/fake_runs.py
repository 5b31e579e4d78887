"""Dataset runs with the fake tracker (``fake_tracker.py``: a "video" is a text file of commands), shared by
the dataset tests. Importing this module puts this folder on ``sys.path`` and on ``PYTHONPATH`` so that
worker processes find ``fake_tracker`` too."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset
from pipelines.dataset_journal import FAILURES_NAME

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
os.environ["PYTHONPATH"] = os.pathsep.join([str(HERE), str(REPO), os.environ.get("PYTHONPATH", "")])
FAKE = "fake_tracker"  #: the track module the runs use


def make_videos(folder: Path, spec: dict[str, str]) -> Path:
    """``folder`` with one fake video per ``name -> commands`` of ``spec``."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, commands in spec.items():
        (folder / name).write_text(commands)
    return folder


def run_fake(videos: Path, out: Path, workers: int = 2, tag: int = 1, **split: object) -> dict:
    """``run_dataset`` of ``videos`` into ``out`` with the fake tracker; the JSON summary."""
    plan = plan_dataset([videos])
    sp = choose_split(plan, split.get("split_test"), split.get("split_file"), 0)  # type: ignore[arg-type]
    opts = RunOptions(workers=workers, progress=False, track_module=FAKE)
    return run_dataset(plan, sp, out, {"tag": tag}, None, opts)


def read_ledger(out: Path) -> dict[str, dict]:
    """The failures ledger of ``out`` by clip id (empty when there is none)."""
    path = out / FAILURES_NAME
    if not path.exists():
        return {}
    return {r["clip"]: r for r in map(json.loads, path.read_text().splitlines())}


def folder_files(out: Path) -> dict[str, bytes]:
    """Every file of a dataset folder (subfolders included) by relative path, locks left out."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and not p.name.endswith(".lock")}  # fmt: skip

"""The one rule for names read from files (hdtf3d.safe_paths, hdtf3d.clip_ids): known answers per rule
family, and the fast path for plain ASCII names agreeing with the full rules on generated names."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from hdtf3d import clip_ids, safe_paths
from hdtf3d.safe_paths import inside_problem, name_problem, real_dir_inside
from tests.shards.hostile import NON_STRINGS, SEEDS, hostile_names

GOOD = ["frames/clip_a.parquet", "audio/RD_Radio34_000_0.wav", "a.", "x-y+z", "clip_\u00e9", "\u4e2d\u6587",
        "frames/" + "n" * 255, "WDA_AmyKlobuchar1_000", "\U0001f600"]  # fmt: skip


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("family", sorted(hostile_names(0, Path("/x"))))
def test_every_hostile_family_is_refused(family: str, seed: int) -> None:
    name = hostile_names(seed, Path("/tmp/OUTSIDE"))[family]
    assert name_problem(name) is not None and name_problem(name, single=True) is not None
    assert clip_ids.clip_id_problem(name) is not None


@pytest.mark.parametrize("value", NON_STRINGS, ids=repr)
def test_non_strings_are_refused(value: object) -> None:
    assert name_problem(value) is not None and clip_ids.clip_id_problem(value) is not None


@pytest.mark.parametrize("name", GOOD)
def test_plain_names_pass(name: str) -> None:
    assert name_problem(name) is None


@pytest.mark.parametrize("seed", range(5))
def test_fast_paths_agree_with_the_full_rules(seed: int) -> None:
    rng = random.Random(seed)
    alphabet = "aZ09_-+./\\: \x00\n\u202e\uff0f\u2025\u00e9" + "ab" * 5
    for _ in range(4000):
        name = "".join(rng.choice(alphabet) for _ in range(rng.randint(0, 12)))
        for single in (False, True):
            assert (name_problem(name, single) is None) == (safe_paths._rules(name, single) is None), name
        assert (clip_ids.clip_id_problem(name) is None) == (clip_ids._rules(name) is None), name


def test_inside_and_real_dirs(tmp_path: Path) -> None:
    root, out = tmp_path / "root", tmp_path / "out"
    (root / "d").mkdir(parents=True)
    out.mkdir()
    (root / "link_out").symlink_to(out)
    (root / "link_in").symlink_to(root / "d")
    assert inside_problem(root, root / "d" / "x") is None
    assert inside_problem(root, root / "link_in" / "x") is None
    assert "symbolic link" in (inside_problem(root, root / "link_out" / "x") or "")
    assert "outside" in (inside_problem(root, root / "d" / ".." / ".." / "out") or "")
    assert real_dir_inside(root, root / "d") and not real_dir_inside(root, root / "link_in")
    assert not real_dir_inside(root, root / "link_out") and not real_dir_inside(root, root / "missing")

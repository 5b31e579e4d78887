"""The identity-switch detector on tracked real clips (docs/in-the-wild.md).

    python scripts/identity_switch_sweep.py DATASET_DIR [--frames 60] [--two-fold]

From every shard of DATASET_DIR (one speaker each) it takes the frames with a face, then:
* false switches: :func:`hdtf3d.quality.identity_switch.find_identity_switches` on each whole clip
  (every frame a single speaker: any switch found is false), and the clip's largest step score;
* switches: for every ordered pair of clips (a, b), the first ``--frames`` face frames of a followed
  by the first ``--frames`` of b, landmarks as tracked (a new person in the same place of the frame: no
  image cut is involved): found when a switch lies within ±1 frame of the join.
Prints one JSON object (counts, score percentiles, the pairs missed).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hdtf3d import read_shard  # noqa: E402
from hdtf3d.quality.identity_switch import (  # noqa: E402
    IdentitySwitchConfig,
    find_identity_switches,
    geometry_descriptor,
    step_scores,
)


def _found(score: np.ndarray, dist: np.ndarray, threshold: float, config: IdentitySwitchConfig) -> list[int]:
    """Positions the detector reports with ``min_score = threshold`` (scores already computed)."""
    ok = np.flatnonzero((score >= threshold) & (dist >= config.min_distance))
    w = config.window
    return [int(t) for t in ok if score[t] >= score[max(0, t - w) : t + w + 1].max()]


def two_fold(faces: dict[str, np.ndarray], n: int, config: IdentitySwitchConfig) -> list[dict]:
    """Held-out check: the threshold set just above (x 1.08) the largest single-clip score of one half of
    the clips (alternate names), measured on the other half: false switches and pairs found."""
    names = sorted(faces)
    single = {k: step_scores(*geometry_descriptor(faces[k]), config.window) for k in names}
    out = []
    for fold in (0, 1):
        tune = [k for i, k in enumerate(names) if i % 2 == fold]
        test = [k for i, k in enumerate(names) if i % 2 != fold]
        threshold = 1.08 * max(float(single[k][0].max()) for k in tune)
        false = sum(len(_found(*single[k], threshold, config)) for k in test)
        found = 0
        pairs = list(itertools.permutations(test, 2))
        for a, b in pairs:
            lm = np.concatenate([faces[a][:n], faces[b][:n]])
            score, dist = step_scores(*geometry_descriptor(lm), config.window)
            found += any(abs(t - n) <= 1 for t in _found(score, dist, threshold, config))
        out.append({"threshold": round(threshold, 2), "held_out_clips": len(test),
                    "held_out_frames": sum(len(faces[k]) for k in test), "false_switches": false,
                    "pairs": len(pairs), "found": found})  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--two-fold", action="store_true", help="only the held-out check (two_fold)")
    args = ap.parse_args()
    config = IdentitySwitchConfig()
    faces: dict[str, np.ndarray] = {}
    for path in sorted((args.dataset / "frames").glob("*.parquet")):
        shard = read_shard(path)
        lm, found = shard.array("landmarks_px"), shard.array("face_found").astype(bool)
        faces[path.stem] = lm[found & np.isfinite(lm).all(axis=(1, 2))]
    if args.two_fold:
        print(json.dumps(two_fold(faces, args.frames, config), indent=1))
        return
    single = {}
    for name, lm in faces.items():
        score, _ = step_scores(*geometry_descriptor(lm), config.window)
        found = find_identity_switches(lm, np.ones(len(lm), bool), config)
        single[name] = {"frames": len(lm), "max_score": round(float(score.max()), 2),
                        "false_switches": [s.frame for s in found]}  # fmt: skip
    n = args.frames
    joins, missed = [], []
    for a, b in itertools.permutations(sorted(faces), 2):
        lm = np.concatenate([faces[a][:n], faces[b][:n]])
        score, _ = step_scores(*geometry_descriptor(lm), config.window)
        found = find_identity_switches(lm, np.ones(len(lm), bool), config)
        hit = [s.frame for s in found if abs(s.frame - n) <= 1]
        joins.append(float(score[n]))
        if not hit:
            missed.append(f"{a}+{b}")
    js = np.asarray(joins)
    print(json.dumps({
        "config": {"window": config.window, "min_score": config.min_score,
                   "min_distance": config.min_distance},
        "single_clips": len(single), "single_frames": sum(s["frames"] for s in single.values()),
        "false_switches": sum(len(s["false_switches"]) for s in single.values()),
        "single_max_score": max(s["max_score"] for s in single.values()),
        "single": single,
        "pairs": len(joins), "found": len(joins) - len(missed),
        "join_score_percentiles": {p: round(float(np.percentile(js, p)), 2) for p in (5, 25, 50, 75, 95)},
    }, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()

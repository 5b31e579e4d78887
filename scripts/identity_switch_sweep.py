"""The identity-switch detector on tracked real clips (docs/in-the-wild.md).

    python scripts/identity_switch_sweep.py DATASET_DIR [--frames 60]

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args()
    config = IdentitySwitchConfig()
    faces: dict[str, np.ndarray] = {}
    for path in sorted((args.dataset / "frames").glob("*.parquet")):
        shard = read_shard(path)
        lm, found = shard.array("landmarks_px"), shard.array("face_found").astype(bool)
        faces[path.stem] = lm[found & np.isfinite(lm).all(axis=(1, 2))]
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

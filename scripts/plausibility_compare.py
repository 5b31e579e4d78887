"""Face plausibility before/after: ``python scripts/plausibility_compare.py BEFORE_DIR AFTER_DIR [--json F]``.

BEFORE_DIR and AFTER_DIR are dataset folders of the same videos tracked by two versions. Per clip it prints
the face-found fraction and the low_confidence frames of both, the frames the after version doubted
(kept, low_confidence) or rejected with a reason (``implausible_reason``), its presence-logit minimum and
1 % quantile, and the lip figures of ``../shared/tools/lip_signal.py`` (lip_r, lip_err_rel,
open_mae_px) of both; then the totals. lip_signal runs with this checkout's python and package.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hdtf3d.shards.reader import read_shard  # noqa: E402

LIP_SIGNAL = Path(__file__).resolve().parents[2] / "shared" / "tools" / "lip_signal.py"
LIP_KEYS = ("lip_r", "lip_err_rel", "open_mae_px")


def lip_figures(shard: Path) -> dict[str, float]:
    out = subprocess.run([sys.executable, str(LIP_SIGNAL), str(shard)], capture_output=True, text=True).stdout
    pairs = (tok.split("=", 1) for tok in out.split() if "=" in tok)
    return {k: float(v) for k, v in pairs if k in LIP_KEYS}


def clip_row(before: Path, after: Path) -> dict[str, Any]:
    b, a = read_shard(before), read_shard(after)
    found_b, found_a = b.array("face_found"), a.array("face_found")
    names = a.table.column_names
    reasons = np.asarray(a.array("implausible_reason"), object) if "implausible_reason" in names else None
    logit = a.array("presence_logit")[found_a] if "presence_logit" in names else np.zeros(0)
    row: dict[str, Any] = {
        "clip": before.stem, "frames": int(found_b.size),
        "found_before": float(found_b.mean()), "found_after": float(found_a.mean()),
        "low_conf_before": int(b.array("low_confidence").sum()),
        "low_conf_after": int(a.array("low_confidence").sum()),
        "doubted": int((reasons[found_a] != "").sum()) if reasons is not None else None,
        "rejected": int((reasons[~found_a] != "").sum()) if reasons is not None else None,
        "logit_min": float(logit.min()) if logit.size else None,
        "logit_p1": float(np.percentile(logit, 1)) if logit.size else None,
    }  # fmt: skip
    for tag, path in (("before", before), ("after", after)):
        row.update({f"{k}_{tag}": v for k, v in lip_figures(path).items()})
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    rows = []
    for before in sorted((args.before / "frames").glob("*.parquet")):
        after = args.after / "frames" / before.name
        if after.exists():
            rows.append(clip_row(before, after))
            cells = (f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rows[-1].items())
            print(" ".join(cells))
    frames = sum(r["frames"] for r in rows)
    lost = sum(round((r["found_before"] - r["found_after"]) * r["frames"]) for r in rows)
    low = sum(r["low_conf_before"] for r in rows), sum(r["low_conf_after"] for r in rows)
    print(f"{len(rows)} clips, {frames} frames; face frames lost {lost}; low_confidence {low[0]} -> {low[1]}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

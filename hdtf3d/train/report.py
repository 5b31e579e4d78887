"""``results.json`` + ``results.md`` of ``make proof`` from ``hdtf3d evaluate --json`` outputs.

``python -m hdtf3d.train.report OUT NAME=EVAL.json ...`` writes OUT/results.json (``{"runs": {NAME: the
evaluate result}, "timings_s": ..., "commands": ...}``, read from OUT/timings.json and OUT/commands.txt when
present, and the fit of ``hdtf3d calibrate`` from OUT/calibration.json)
and OUT/results.md: per run the overall table (model, still mean, shifted ground truth) and the
per-clip table, plus whether the issue's bar holds (``checks``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from hdtf3d.shards.writer import atomic_write_bytes

PREDICTORS = ("model", "mean", "shifted", "ref_mean")
OVERALL = ("LDE_mm", "LVE_mm", "EDE_mm", "EVE_mm", "mouth_open_r", "mouth_open_r_detected")


def _f(v: Any, digits: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _sync(ls: dict[str, Any] | None) -> str:
    if not ls or ls.get("r_best") is None:
        return "n/a"
    return f"{_f(ls['r_lag0'], 2)} / {_f(ls['r_best'], 2)} @ {ls['best_lag']:+d}"


def checks(result: dict[str, Any]) -> dict[str, bool | None]:
    """The issue's bar on one evaluate result (None where a figure is missing)."""
    m, mean, sh = result["model"], result["mean"], result["shifted"]
    sync = m.get("lip_sync") or {}

    def lt(a: Any, b: Any) -> bool | None:
        return None if a is None or b is None else bool(a < b)

    lag, r0 = sync.get("best_lag"), sync.get("r_lag0")
    lde = lt(m["LDE_mm"], min(x for x in (mean["LDE_mm"], sh.get("LDE_mm")) if x is not None))
    lve = None if m["LVE_mm"] is None else bool(m["LVE_mm"] <= mean["LVE_mm"])
    out = {"LDE_mm below both baselines": lde, "LVE_mm at most the still mean's": lve,
           "mouth-opening r vs tracked >= 0.4": None if r0 is None else bool(r0 >= 0.4),
           "best lag within +-1 frame": None if lag is None else bool(abs(lag) <= 1)}
    if "ref_mean" in result:  # the reference's own mean held still: what the audio must add to
        out["LDE_mm below the reference mean's"] = lt(m["LDE_mm"], result["ref_mean"]["LDE_mm"])
    return out


def _reference_note(result: dict[str, Any]) -> str:
    """How the run used speaker references (``evaluate --reference-seconds``), for its heading."""
    ref = result.get("reference_s") or 0
    if ref == "auto":
        used = result.get("referenced_clips", 0)
        return (f"; reference auto: {used} of {result['clips']} clips' first 2 s = their speaker's reference "
                "(model offset, `ref_mean`), not scored")
    return (f"; each clip's first {ref:g} s = its speaker's reference (model offset, `ref_mean`), not scored"
            if ref else "; no speaker reference")


def run_markdown(name: str, result: dict[str, Any]) -> list[str]:
    """The overall and per-clip tables of one evaluate result."""
    lines = [f"### {name}: split {result['split']}, {result['clips']} clips, {result['windows']} windows "
             f"of {result['window']} frames, unseen speakers style '{result['unseen_style']}'"
             + _reference_note(result), "",
             "| predictor | " + " | ".join(f"`{k}`" for k in OVERALL)
             + " | sync vs tracked (r0 / best @ lag) | sync vs detected |", "|---" * (len(OVERALL) + 3) + "|"]
    for p in (p for p in PREDICTORS if p in result):
        s = result[p]
        lines.append(f"| {p} | " + " | ".join(_f(s.get(k)) for k in OVERALL)
                     + f" | {_sync(s.get('lip_sync'))} | {_sync(s.get('lip_sync_detected'))} |")
    lines += ["", "| clip | speaker | fps | frames | style | LDE_mm model / mean / shifted | LVE_mm model / "
              "mean | mouth r model | sync vs tracked | sync vs detected |", "|---" * 10 + "|"]
    for c in result["per_clip"]:
        m, mean, sh = c["model"], c["mean"], c.get("shifted") or {}
        lines.append(f"| {c['clip']} | {c['speaker']} | {c['fps']:g} | {c['frames']} | {c['style']} | "
                     f"{_f(m['LDE_mm'], 2)} / {_f(mean['LDE_mm'], 2)} / {_f(sh.get('LDE_mm'), 2)} | "
                     f"{_f(m['LVE_mm'], 3)} / {_f(mean['LVE_mm'], 3)} | {_f(m['mouth_open_r'], 2)}"
                     f"{'' if c.get('lip_sync_scored', True) else ' (still mouth)'} | "
                     f"{_sync(m['lip_sync'])} | {_sync(m['lip_sync_detected'])} |")
    if result.get("still_mouth_clips"):
        lines += ["", f"Not in the overall mouth r and sync: {', '.join(result['still_mouth_clips'])} (the "
                  f"detected inner-lip opening spreads less than {result['min_articulation']:g} of the face "
                  "box: the face does not articulate, so there is no lip sync to measure)"]
    lines += ["", "Checks: " + "; ".join(f"{k}: {'n/a' if v is None else 'yes' if v else 'NO'}"
                                          for k, v in checks(result).items()), ""]
    return lines


def _models_said(doc: dict[str, Any]) -> list[str]:
    """Which checkpoint scored which run: the refit (or the held-out run) the test split, and with
    ``FINAL=all`` the release model (every clip, test speakers too) the other folders."""
    cal = doc["calibration"]
    if not cal:
        return []
    ch = cal["chosen"]

    def seeds(key: str) -> str:
        return f" (the mean of {len(doc[key]['members'])} seeds)" if doc[key] else ""

    name = "proof.pt (scores the test split)" if doc["release"] else "final.pt"
    refit = f"{name}: the same recipe refitted on every training speaker{seeds('ensemble')}, with the " \
            "calibration of the run that held out"
    model = refit if doc["refit"] else f"{name} calibrated on held-out training speakers"
    lines = [f"{model} {', '.join(cal['val_speakers'])} ({cal['windows']} windows): advance "
             f"{ch['advance_frames']} frames, smoothing sigma {ch['smooth_frames']:g} frames, shrink "
             f"{ch['shrink']:g}", ""]
    if doc["release"]:
        scores = "scores the other folders" if any(k.startswith("other") for k in doc["runs"]) else \
            "no other folder scored here"
        lines += [f"final.pt ({scores}): the same recipe trained on every clip, the test speakers' too "
                  f"(train --split all){seeds('ensemble_release')}, with the same calibration; the test "
                  "split's figures below come from proof.pt, which never saw a test speaker", ""]
    return lines


def main(argv: list[str]) -> int:
    """OUT NAME=EVAL.json ... -> OUT/results.json, OUT/results.md."""
    if len(argv) < 2 or any("=" not in a for a in argv[1:]):
        print("usage: python -m hdtf3d.train.report OUT NAME=EVAL.json ...", file=sys.stderr)
        return 2
    out = Path(argv[0])
    runs = {a.split("=", 1)[0]: json.loads(Path(a.split("=", 1)[1]).read_text()) for a in argv[1:]}
    doc: dict[str, Any] = {"runs": runs, "checks": {k: checks(v) for k, v in runs.items()}}
    for key, name in (("timings_s", "timings.json"), ("commands", "commands.txt"),
                      ("calibration", "calibration.json"), ("refit", "refit.json"),
                      ("ensemble", "ensemble.json"), ("release", "release.json"),
                      ("ensemble_release", "ensemble_release.json")):
        path = out / name
        if not path.exists():
            doc[key] = None
        else:
            text = path.read_text()
            doc[key] = json.loads(text) if name.endswith(".json") else text.splitlines()
    lines = ["# make proof: results", ""]
    lines += _models_said(doc)
    for name, result in runs.items():
        lines += run_markdown(name, result)
    if doc["timings_s"]:
        lines += ["| step | seconds |", "|---|---|"] + [f"| {k} | {v} |" for k, v in doc["timings_s"].items()]
    if doc["commands"]:
        lines += ["", "```", *doc["commands"], "```"]
    atomic_write_bytes(out / "results.json", json.dumps(doc, indent=2).encode())
    atomic_write_bytes(out / "results.md", ("\n".join(lines) + "\n").encode())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

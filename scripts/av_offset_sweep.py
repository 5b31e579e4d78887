"""How well the audio-video offset estimator finds known shifts: ``python scripts/av_offset_sweep.py DIR``.

For every shard of the dataset folder DIR that has a wav, the estimator runs on the stored landmarks with
the audio as stored and shifted by each of ``--shifts`` frames (``hdtf3d.quality.av_offset.shift_audio``);
a case passes when the estimate moves by the shift ±1 frame. Prints one row per clip, then the pass rate,
the unshifted raw lags (median, spread, in frames and seconds) and the cost per clip. ``--json F`` also
writes the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import wave
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hdtf3d.quality.av_offset import estimate_av_offset, shift_audio  # noqa: E402
from hdtf3d.shards.layout import ShardLayout  # noqa: E402
from hdtf3d.shards.reader import read_shard  # noqa: E402


def read_wav(path: Path) -> tuple[np.ndarray, int]:
    with wave.open(str(path)) as w:
        raw = np.frombuffer(w.readframes(w.getnframes()), np.int16)
        return raw.astype(np.float64) / 32768.0, w.getframerate()


def _short(x: float | None) -> str:
    return "n/a" if x is None else f"{x:+.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("directory", type=Path)
    ap.add_argument("--shifts", default="-6,-3,3,6", help="frames, comma-separated")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    shifts = [int(s) for s in args.shifts.split(",")]
    layout = ShardLayout.of(args.directory)
    rows, costs = [], []
    for shard_path in layout.shards():
        shard = read_shard(shard_path)
        clip = shard.metadata["clip_id"]
        wav = layout.wav(clip)
        if not wav.is_file():
            continue
        samples, sr = read_wav(wav)
        fps = float(shard.metadata["fps"])
        lm, ff, ts = shard.array("landmarks_px"), shard.array("face_found"), shard.array("timestamp_s")
        t0 = time.perf_counter()
        base = estimate_av_offset(lm, ff, samples, sr, ts, fps)
        costs.append(time.perf_counter() - t0)
        moved = [estimate_av_offset(lm, ff, shift_audio(samples, sr, s / fps), sr, ts, fps) for s in shifts]
        row = {"clip": clip, "fps": fps, "frames": len(ts), "base": base.to_json(),
               "shifted": {s: m.to_json() for s, m in zip(shifts, moved, strict=True)}}
        row["ok"] = {s: (base.raw_lag_frames is not None and m.raw_lag_frames is not None
                         and abs(m.raw_lag_frames - base.raw_lag_frames - s) <= 1.0)
                     for s, m in zip(shifts, moved, strict=True)}
        rows.append(row)
        cells = " ".join(f"{s:+d}:{_short(m.raw_lag_frames)}"
                         for s, m in zip(shifts, moved, strict=True))
        print(f"{clip:40s} {fps:4.0f} fps  raw {_short(base.raw_lag_frames)}  conf {_short(base.confidence)}"
              f"  {cells}  {'ok' if all(row['ok'].values()) else 'MISS'}", flush=True)
    cases = [ok for r in rows for ok in r["ok"].values()]
    raw = np.array([r["base"]["raw_lag_frames"] for r in rows if r["base"]["raw_lag_frames"] is not None])
    raw_s = np.array([r["base"]["raw_lag_frames"] / r["fps"] for r in rows
                      if r["base"]["raw_lag_frames"] is not None])
    summary = {
        "clips": len(rows), "cases": len(cases), "passed": int(sum(cases)),
        "pass_rate": float(np.mean(cases)) if cases else None,
        "raw_lag_frames": {"median": float(np.median(raw)), "p25": float(np.percentile(raw, 25)),
                           "p75": float(np.percentile(raw, 75)), "min": float(raw.min()),
                           "max": float(raw.max())},
        "raw_lag_s_median": float(np.median(raw_s)),
        "cost_s_per_clip": {"median": float(np.median(costs)), "max": float(np.max(costs))},
        "frames_per_clip_median": float(np.median([r["frames"] for r in rows])),
    }
    print(json.dumps(summary, indent=1))
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

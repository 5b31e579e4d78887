"""Shot cuts end to end on real clips (docs/in-the-wild.md): concatenations tracked with and without the
split, and what each side of the cut looks like.

    python scripts/shot_sweep.py OUT_DIR [--pairs N] [--reframes N] [--media DIR]
    python scripts/shot_sweep.py OUT_DIR --summary     # the figures, from OUT_DIR/sweep.jsonl
    python scripts/shot_sweep.py OUT_DIR --false-cuts DATASET_DIR   # cuts found in single-shot clips

Two kinds of input, each 100 + 100 frames written at 25 fps (letterboxed to 512 x 512, re-encoded, with
the sources' audio):
* two speakers: the first 100 frames of corpus clip i, then of clip i + 1 (sorted names);
* one speaker, two framings: frames 0-99 of a clip, then frames 100-199 as a 70 % centre crop.

Per input it tracks (landmark fit, demo assets) with the split (default config) and without
(``SegmentConfig(enabled=False)``, the control), and writes one JSON line to OUT_DIR/sweep.jsonl:
the cuts found; per side the residual of the 4 frames next to the cut over its shot's p95; the largest
frame-to-frame rotation change in the 3 frames before the cut over the shot's median change (a ramp
shows as a large ratio in the control); and the distance of the two sides' shapes beta.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hdtf3d import read_shard  # noqa: E402
from hdtf3d.assets.registry import resolve_assets  # noqa: E402
from hdtf3d.media.audio import load_audio  # noqa: E402
from hdtf3d.quality.segments import SegmentConfig  # noqa: E402
from hdtf3d.shards.layout import ShardLayout  # noqa: E402
from pipelines.track import ClipSpec, TrackConfig, track_clip, used_assets  # noqa: E402
from tests.video_files import decoded_frames, encode_av  # noqa: E402

FPS, RATE, N, SIDE = 25, 16000, 100, 512


def _square(img: np.ndarray, zoom: float = 1.0) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    if zoom != 1.0:
        ch, cw = int(h * zoom), int(w * zoom)
        img = img[(h - ch) // 2 : (h - ch) // 2 + ch, (w - cw) // 2 : (w - cw) // 2 + cw]
        h, w = img.shape[:2]
    s = SIDE / max(h, w)
    small = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    out = np.zeros((SIDE, SIDE, 3), np.uint8)
    y, x = (SIDE - small.shape[0]) // 2, (SIDE - small.shape[1]) // 2
    out[y : y + small.shape[0], x : x + small.shape[1]] = small
    return out


def _part(src: Path, start: int, zoom: float = 1.0) -> tuple[list[np.ndarray], np.ndarray]:
    frames = [_square(f, zoom) for f in decoded_frames(src, start, N)]
    audio = load_audio(src, None, None)
    samples = audio.samples if audio is not None else np.zeros(0, np.float32)
    s0 = start * RATE // FPS
    part = samples[s0 : s0 + N * RATE // FPS]
    return frames, np.pad(part, (0, N * RATE // FPS - len(part)))


def _side_figures(res: np.ndarray, rot: np.ndarray, lo: int, hi: int, cut: int) -> dict[str, float]:
    near = slice(max(lo, cut - 4), cut) if hi == cut else slice(cut, min(hi, cut + 4))
    p95 = float(np.nanpercentile(res[lo:hi], 95))
    step = np.degrees(np.linalg.norm(np.diff(rot[lo:hi], axis=0), axis=1))
    edge = step[-3:] if hi == cut else step[:3]
    return {"residual_near_over_p95": float(np.nanmax(res[near])) / p95,
            "rotation_step_near_over_median": float(np.nanmax(edge) / max(np.nanmedian(step), 1e-6))}


def _figures(results: list, cut_at: int) -> dict:
    shards = [read_shard(r.shard_path) for r in results]
    res = np.concatenate([s.array("reprojection_px") for s in shards]).astype(np.float64)
    rot = np.concatenate([s.array("cam_rotation") for s in shards]).astype(np.float64)
    cuts = shards[0].metadata["stats"]["shots"]["cuts"]
    cut = int(cuts[0]["frame"]) if len(cuts) == 1 else cut_at
    betas = [np.asarray(s.metadata["identity"]["shape"], float) for s in shards]
    return {"cuts": cuts, "before": _side_figures(res, rot, 0, cut, cut),
            "after": _side_figures(res, rot, cut, len(res), cut),
            "beta_distance": float(np.linalg.norm(betas[0] - betas[-1])) if len(betas) > 1 else None}


def run_one(video: Path, out: Path, assets: object, config: TrackConfig) -> dict:
    row: dict = {"video": video.stem}
    for name, cfg in (("split", config), ("whole", replace(config, segments=SegmentConfig(enabled=False)))):
        folder = out / name / video.stem
        ShardLayout.for_writing(folder)
        t0 = time.perf_counter()
        r = track_clip(ClipSpec(video.stem, video), folder, cfg, assets)  # type: ignore[arg-type]
        row[name] = {**_figures(r.shots or [r], N), "wall_s": round(time.perf_counter() - t0, 2)}
    return row


def summary(rows: list[dict]) -> dict:
    """The figures of docs/in-the-wild.md from the sweep's rows, per kind of input."""
    out = {}
    for kind in sorted({r["kind"] for r in rows}):
        mine = [r for r in rows if r["kind"] == kind]

        def worst(run: str, key: str, rows: list[dict] = mine) -> list[float]:
            return [max(r[run]["before"][key], r[run]["after"][key]) for r in rows]

        exact = [r for r in mine
                 if len(r["split"]["cuts"]) == 1 and abs(r["split"]["cuts"][0]["frame"] - N) <= 1]

        def spread(key: str, run: str, exact: list[dict] = exact) -> dict[str, float]:
            values = worst(run, key, exact) if exact else [float("nan")]
            return {"median": round(float(np.median(values)), 2), "max": round(float(np.max(values)), 2),
                    "at_most_1": int(sum(v <= 1.0 for v in values))}

        out[kind] = {
            "inputs": len(mine),
            "cut_within_1_frame": len(exact),
            "missed": [r["name"] for r in mine if r not in exact],
            "sources": sorted({c["source"] for r in mine for c in r["split"]["cuts"]}),
            **{key: {run: spread(key, run) for run in ("split", "whole")}
               for key in ("residual_near_over_p95", "rotation_step_near_over_median")},
            "beta_distance_median": round(float(np.median([r["split"]["beta_distance"] for r in exact])), 3)
            if exact else None,
            "wall_s_median": {run: float(np.median([r[run]["wall_s"] for r in mine]))
                              for run in ("split", "whole")},
        }  # fmt: skip
    return out


def false_cuts(dataset: Path) -> dict:
    """Cuts and identity switches found in single-shot clips (every one false): each shard of ``dataset``
    with the signatures of its source video's frames (decoded again) and its stored landmarks."""
    from hdtf3d.media.decode import iter_frame_batches
    from hdtf3d.quality.segments import segment_clip
    from hdtf3d.quality.shots import frame_signature

    out, frames = {}, 0
    for path in sorted((dataset / "frames").glob("*.parquet")):
        shard = read_shard(path)
        source = Path(shard.metadata["source"]["path"])
        sig = np.concatenate([frame_signature(b.images) for b in iter_frame_batches(source, 32)])
        n = min(len(sig), shard.num_frames)
        found = shard.array("face_found")[:n].astype(bool)
        seg = segment_clip(sig[:n], shard.array("landmarks_px")[:n], found)
        out[path.stem] = [c.to_json() for c in seg.cuts]
        frames += n
    return {"clips": len(out), "frames": frames, "cuts": sum(len(v) for v in out.values()),
            "with_cuts": {k: v for k, v in out.items() if v}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("out", type=Path)
    ap.add_argument("--summary", action="store_true", help="only summarise OUT_DIR/sweep.jsonl")
    ap.add_argument("--false-cuts", type=Path, metavar="DATASET_DIR",
                    help="only count the cuts found in the single-shot clips of a tracked dataset folder")
    ap.add_argument("--pairs", type=int, default=15)
    ap.add_argument("--reframes", type=int, default=10)
    ap.add_argument("--media", type=Path, default=REPO.parent / "shared" / "media" / "corpus")
    args = ap.parse_args()
    if args.false_cuts is not None:
        print(json.dumps(false_cuts(args.false_cuts), indent=1))
        return
    if args.summary:
        rows = [json.loads(line) for line in (args.out / "sweep.jsonl").read_text().splitlines()]
        print(json.dumps(summary(rows), indent=1))
        return
    clips = sorted(args.media.glob("*.mp4"))
    config = TrackConfig(encoders=False)
    assets = used_assets(config, resolve_assets(None))
    args.out.mkdir(parents=True, exist_ok=True)
    inputs = args.out / "inputs"
    inputs.mkdir(exist_ok=True)
    jobs = []
    for a, b in list(zip(clips, clips[1:], strict=False))[: args.pairs]:
        jobs.append(("two", f"{a.stem}+{b.stem}", _part(a, 0), _part(b, 0)))
    long = [c for c in clips if len(decoded_frames(c, 0, 2 * N)) >= 2 * N][: args.reframes]
    for c in long:
        jobs.append(("reframe", f"{c.stem}+zoom", _part(c, 0), _part(c, N, zoom=0.7)))
    with (args.out / "sweep.jsonl").open("w") as log:
        for kind, name, (fa, aa), (fb, ab) in jobs:
            video = encode_av(inputs / f"{kind}_{len(list(inputs.iterdir()))}.mkv", fa + fb,
                              np.concatenate([aa, ab]))  # fmt: skip
            row = {"kind": kind, "name": name, **run_one(video, args.out, assets, config)}
            log.write(json.dumps(row) + "\n")
            log.flush()
            print(kind, name, row["split"]["cuts"], flush=True)


if __name__ == "__main__":
    main()

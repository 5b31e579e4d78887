"""``make bench`` entry point: ``python -m benchmarks.run [--only NAME[,NAME]] [--smoke] [--long-minutes M]``.

Runs the benchmark families in one process (the memory family spawns one child per input, the
dataset family its worker pool), prints a Markdown report on stdout and writes the JSON record to
``benchmarks/results/latest.json`` (``--output`` elsewhere; smoke runs write only with ``--output``).
With ``--only``, the families not run keep their figures from the file written to (each family records
the run that measured it: ``run``), so a partial run never drops the others' results.
Exit status 1 when any family failed (its error is in the report).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from benchmarks import (
    dataset_scale,
    dataset_workers,
    end_to_end,
    fitting,
    landmark_fit,
    landmarks_only,
    memory,
    precision,
    stages,
)
from benchmarks.common import (
    NOISE_NOTE,
    RESULTS_JSON,
    BenchSettings,
    FamilyResult,
    machine_info,
    render_markdown,
)
from benchmarks.workbench import Workbench
from hdtf3d.json_values import json_ready

FAMILIES: dict[str, Callable[[Workbench], FamilyResult]] = {
    "fitting": fitting.run,
    "landmark_fit": landmark_fit.run,
    "stages": stages.run,
    "encoder_ratio": end_to_end.run_encoder_ratio,
    "baseline": end_to_end.run_baseline,
    "dataset": dataset_workers.run,
    "dataset_scale": dataset_scale.run,
    "memory": memory.run,
    "precision": precision.run,
    "landmarks_only": landmarks_only.run,
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.splitlines()[0])
    ap.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="NAME",
        help=f"run only these families (repeat or comma-separate): {', '.join(FAMILIES)}",
    )
    ap.add_argument("--smoke", action="store_true", help="tiny inputs (~10 frames): checks the harness only")
    ap.add_argument(
        "--long-minutes",
        type=float,
        default=None,
        help="length of the memory benchmark's long input in minutes (default 1; the issue's 10)",
    )
    ap.add_argument("--frames", type=int, default=None, help="demo-clip frames for the per-clip families")
    ap.add_argument("--output", type=Path, default=None, help=f"JSON record (default {RESULTS_JSON})")
    return ap.parse_args(argv)


def selected(only: list[str]) -> list[str]:
    names = [n.strip() for item in only for n in item.split(",") if n.strip()]
    unknown = [n for n in names if n not in FAMILIES]
    if unknown:
        raise SystemExit(f"unknown benchmark family {unknown}; choose from {', '.join(FAMILIES)}")
    return [n for n in FAMILIES if not names or n in names]


def settings_from(args: argparse.Namespace) -> BenchSettings:
    settings = BenchSettings.smoke_settings() if args.smoke else BenchSettings()
    if args.long_minutes is not None:
        settings = replace(settings, long_s=60.0 * args.long_minutes)
    if args.frames is not None:
        settings = replace(settings, frames=args.frames)
    return settings


def run_families(names: list[str], bench: Workbench) -> list[FamilyResult]:
    """Run each family; a failure is recorded in its result and the others still run."""
    results = []
    for name in names:
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            res = FAMILIES[name](bench)
        except Exception as err:  # noqa: BLE001 - report every failure, keep benchmarking
            traceback.print_exc(file=sys.stderr)
            res = FamilyResult(name, name, error=f"{type(err).__name__}: {err}".splitlines()[0])
        res.wall_s = time.perf_counter() - t0
        print(f"[bench] {name} done in {res.wall_s:.0f} s", file=sys.stderr, flush=True)
        results.append(res)
    return results


def merged(record: dict[str, Any], previous: dict[str, Any]) -> dict[str, Any]:
    """``record`` (a partial run) with the families of ``previous`` it did not run, in FAMILIES order.

    A kept family keeps its own ``run`` (the earlier run's date, commit, load, mode and settings; taken
    from ``previous``'s machine when it has none)."""
    machine = previous.get("machine", {})
    earlier = {k: machine.get(k) for k in ("date", "git_commit", "load_avg_start", "load_avg_end")}
    earlier |= {"mode": previous.get("mode"), "settings": previous.get("settings")}
    families = {n: f if "run" in f else f | {"run": earlier} for n, f in previous.get("families", {}).items()}
    families |= record["families"]
    order = [n for n in FAMILIES if n in families] + [n for n in families if n not in FAMILIES]
    return record | {"families": {n: families[n] for n in order}}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    names = selected(args.only)
    settings = settings_from(args)
    machine = machine_info()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="hdtf3d-bench-") as tmp:
        results = run_families(names, Workbench(settings, Path(tmp)))
    machine["load_avg_end"] = [round(x, 2) for x in os.getloadavg()]
    print(render_markdown(machine, results, settings))
    mode = "smoke" if settings.smoke else "full"
    run_info = {k: machine.get(k) for k in ("date", "git_commit", "load_avg_start", "load_avg_end")}
    run_info |= {"mode": mode, "settings": asdict(settings)}
    record = {
        "format": "hdtf3d-bench/1",
        "machine": machine,
        "mode": mode,
        "settings": asdict(settings),
        "note": NOISE_NOTE,
        "wall_s": time.perf_counter() - t0,
        "families": {r.name: r.to_json() | {"run": run_info} for r in results},
    }
    output = args.output or (None if settings.smoke else RESULTS_JSON)
    if output is not None:
        if len(names) < len(FAMILIES) and output.is_file():
            record = merged(record, json.loads(output.read_text()))
        output.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(json_ready(record), indent=2, default=str, allow_nan=False)
        output.write_text(text + "\n")
        print(f"\nJSON: {output}")
    return 1 if any(r.error for r in results) else 0


if __name__ == "__main__":
    raise SystemExit(main())

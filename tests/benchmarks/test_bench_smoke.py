"""The benchmark harness in --smoke mode (tiny inputs): checks the report's structure, never timings."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
FAMILIES = (
    "fitting", "landmark_fit", "stages", "encoder_ratio", "baseline", "dataset", "dataset_scale", "memory",
    "precision", "landmarks_only",
)
GOALS = {  # family -> goal strings its summary rows must carry
    "fitting": {"<= 1", "<= 0.1"},
    "encoder_ratio": {">= 0.8"},
    "baseline": {">= 3"},
    "dataset": {">= 1.6"},
    "dataset_scale": {"<= 1.5", "<= 30"},
    "memory": {"<= 1.2"},
    "precision": {">= 3"},
    "landmarks_only": {">= 60", ">= 45", ">= 2", "<= 0.5"},
}


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, str]:
    out = tmp_path_factory.mktemp("bench") / "smoke.json"
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.run", "--smoke", "--output", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text()), proc.stdout


def test_record_has_machine_and_every_family(smoke_run: tuple[dict, str]) -> None:
    record, _ = smoke_run
    assert record["format"] == "hdtf3d-bench/1"
    assert record["mode"] == "smoke"
    assert record["machine"]["cpu_count"] >= 1
    assert record["machine"]["date"][:4].isdigit()
    assert list(record["families"]) == list(FAMILIES)
    for name, fam in record["families"].items():
        assert fam["error"] is None, (name, fam["error"])
        assert fam["rows"], name
        for row in fam["rows"]:
            assert isinstance(row["value"], float) and math.isfinite(row["value"]), (name, row)
            assert row["unit"]
            assert (row["met"] is None) == (row["goal"] == ""), (name, row)
        goals = {r["goal"] for r in fam["rows"] if r["goal"]}
        assert GOALS.get(name, set()) <= goals, (name, goals)


def test_stage_table_covers_both_resolutions(smoke_run: tuple[dict, str]) -> None:
    record, _ = smoke_run
    stages = record["families"]["stages"]
    headers, rows = stages["table"]["headers"], stages["table"]["rows"]
    assert len(headers) == 3 and "512x512" in headers[1] and "1280x720" in headers[2]
    names = [r[0] for r in rows]
    for stage in ("decode", "detection", "mesh", "iris", "crop", "encoders", "fit", "smooth"):
        assert any(stage in n for n in names), stage
    for res in ("512", "720p"):
        ms = stages["details"][res]["ms_per_frame"]
        assert all(v > 0 for v in ms.values()), ms


def test_memory_and_dataset_measured_what_they_say(smoke_run: tuple[dict, str]) -> None:
    record, _ = smoke_run
    mem = record["families"]["memory"]["details"]
    assert mem["long"]["frames"] > mem["short"]["frames"] > 0
    assert mem["short"]["peak_rss_mb"] > 10
    ds = record["families"]["dataset"]["details"]
    assert ds["workers_1"]["frames"] == ds["workers_2"]["frames"] == ds["workers_4"]["frames"] > 0
    assert ds["files_compared"] > 0 and ds["files_differing"] == []


def test_landmarks_only_measured_each_figure_and_its_floor(smoke_run: tuple[dict, str]) -> None:
    fam = smoke_run[0]["families"]["landmarks_only"]
    details = fam["details"]
    assert details["encoders"].startswith("encoders: auto -> off")  # demo assets: landmarks only
    loop = details["stage_loop"]
    assert "perception" in loop["stage_seconds"] and "encode" not in loop["stage_seconds"]
    calls = loop["model_calls"]
    assert calls["face_mesh"] >= loop["frames"] > 0 and calls["iris"] > 0 and calls["detector_full"] > 0
    floors = details["floors"]
    assert set(floors["model_ms"]) == set(calls) and all(v > 0 for v in floors["model_ms"].values())
    assert floors["decode_frames"] == loop["frames"] and details["stage_floor_ms"] > 0
    procs = details["processes"]
    assert procs["landmarks"]["frames"] == loop["frames"]
    assert all(r["cpu_s"] > 0 for r in procs["one_frame"]) and procs["imports"]["cpu_s"] > 0
    headers, rows = fam["table"]["headers"], fam["table"]["rows"]
    assert headers[2].startswith("floor") and rows[-1][0] == "total"
    assert {"decode", "fit", "write"} <= {r[0] for r in rows}
    metrics = [r["metric"] for r in fam["rows"]]
    assert any("import floor" in m for m in metrics) and any("its floor" in m for m in metrics)


def test_markdown_report_on_stdout(smoke_run: tuple[dict, str]) -> None:
    _, stdout = smoke_run
    assert "| benchmark | figure | value | goal | met |" in stdout
    assert "CPU cores" in stdout and "noisy under load" in stdout
    assert "SMOKE" in stdout


def test_dataset_folders_identical_is_a_goal(smoke_run: tuple[dict, str]) -> None:
    record, _ = smoke_run
    rows = {r["metric"]: r for r in record["families"]["dataset"]["rows"]}
    row = rows["files differing between the worker counts' folders"]
    assert row["goal"] == "<= 0" and row["met"] is True and row["value"] == 0


def test_a_differing_file_is_a_goal_not_met() -> None:
    from benchmarks.dataset_workers import differences, identity_row

    same = {"frames/a.parquet": "1", "_manifest.json": "2"}
    assert identity_row(differences({1: same, 2: same, 4: same})).met is True
    other = {**same, "frames/a.parquet": "3"}
    diff = differences({1: same, 2: other, 4: same})
    assert diff == ["frames/a.parquet"]
    row = identity_row(diff)
    assert row.met is False and row.value == 1 and row.goal == "<= 0"
    missing = {"_manifest.json": "2"}
    assert identity_row(differences({1: same, 2: same, 4: missing})).met is False  # a file only in some


def test_precision_measures_whole_processes(smoke_run: tuple[dict, str]) -> None:
    record, _ = smoke_run
    fam = record["families"]["precision"]
    whole = fam["details"]["whole_process"]
    assert set(whole) == {"fp32", "auto"}
    assert all(w["returncode"] == 0 and w["wall_s"] > 0 for w in whole.values())
    (goal,) = [r for r in fam["rows"] if r["goal"]]
    assert "whole processes" in goal["metric"]

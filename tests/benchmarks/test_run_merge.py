"""``benchmarks.run --only``: the families not run keep their figures, each with the run that measured it."""

from __future__ import annotations

from benchmarks.run import FAMILIES, merged


def test_a_partial_run_keeps_the_other_families_and_their_run() -> None:
    previous = {
        "machine": {"date": "d0", "git_commit": "c0", "load_avg_start": [1.0], "load_avg_end": [1.5]},
        "mode": "full", "settings": {"frames": 100},
        "families": {"stages": {"title": "S", "rows": [1]}, "dataset": {"title": "D old", "rows": [2]},
                     "gone": {"title": "G", "rows": []}},
    }  # fmt: skip
    new = {"dataset": {"title": "D new", "run": {"date": "d1"}}, "landmarks_only": {"title": "L", "run": {}}}
    record = {"machine": {"date": "d1"}, "families": new}
    out = merged(record, previous)
    names = list(out["families"])
    assert names == [n for n in FAMILIES if n in names] + ["gone"]  # FAMILIES order, unknown ones last
    assert set(names) == {"stages", "dataset", "landmarks_only", "gone"}
    assert out["families"]["dataset"]["title"] == "D new"  # the re-run family replaces the old one
    kept = out["families"]["stages"]
    assert kept["rows"] == [1] and kept["run"]["date"] == "d0" and kept["run"]["git_commit"] == "c0"
    assert kept["run"]["settings"] == {"frames": 100} and kept["run"]["load_avg_end"] == [1.5]
    assert out["machine"] == {"date": "d1"}


def test_a_kept_family_that_already_records_its_run_keeps_that_one() -> None:
    previous = {"machine": {"date": "d1"}, "families": {"stages": {"rows": [], "run": {"date": "d0"}}}}
    out = merged({"machine": {"date": "d2"}, "families": {}}, previous)
    assert out["families"]["stages"]["run"] == {"date": "d0"}

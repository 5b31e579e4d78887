"""docs/benchmarks.md carries the rendering of benchmarks/results/latest.json, not hand-edited figures."""

from __future__ import annotations

import json

import pytest

from benchmarks import render_docs


def test_the_benchmarks_page_is_the_rendering_of_the_latest_results() -> None:
    results = json.loads(render_docs.RESULTS.read_text())
    page = render_docs.PAGE.read_text()
    assert render_docs.rendered_page(page, results) == page, "run: python -m benchmarks.render_docs"


def test_every_recorded_figure_appears_and_a_missing_one_is_not_measured() -> None:
    results = {
        "machine": {"date": "d", "git_commit": "c"}, "mode": "smoke", "wall_s": 1.0,
        "families": {"f": {"title": "T", "rows": [
            {"metric": "a", "value": 1.23456, "unit": "ms", "goal": "<= 2", "met": True},
            {"metric": "b", "value": float("nan"), "unit": "s", "goal": "", "met": None},
        ]}},
    }  # fmt: skip
    block = render_docs.render(results)
    assert "| a | 1.23 | ms | <= 2 | met |" in block
    assert "| b | not measured | s | — | — |" in block
    with pytest.raises(ValueError, match="markers"):
        render_docs.rendered_page("no markers here", results)


def test_a_family_kept_from_an_earlier_run_says_which_run_measured_it() -> None:
    results = {
        "machine": {"date": "today", "git_commit": "new"}, "mode": "full", "wall_s": 1.0,
        "families": {
            "old": {"title": "Old", "rows": [], "run": {
                "date": "yesterday", "git_commit": "abc", "mode": "full", "load_avg_start": [1.0],
                "load_avg_end": [2.0]}},
            "new": {"title": "New", "rows": [], "run": {"date": "today", "git_commit": "new"}},
        },
    }  # fmt: skip
    block = render_docs.render(results)
    assert block.count("Measured in the earlier run") == 1
    assert "earlier run of yesterday (commit `abc`, mode full); load average [1.0]" in block

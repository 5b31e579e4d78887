"""json_ready: NaN / inf become null at any depth; other values pass unchanged."""

from __future__ import annotations

import json
import math

from hdtf3d.json_values import json_ready


def test_non_finite_floats_become_null_at_any_depth() -> None:
    value = {"a": math.nan, "b": [1.5, math.inf, (2, -math.inf)], "c": {"d": "x", "e": None, "f": 3}}
    assert json_ready(value) == {"a": None, "b": [1.5, None, [2, None]], "c": {"d": "x", "e": None, "f": 3}}
    json.dumps(json_ready(value), allow_nan=False)  # strict JSON accepts it

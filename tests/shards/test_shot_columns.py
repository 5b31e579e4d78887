"""Schema 2.1 shot columns (``shot_index``, ``shot_cut``) in the shard checks: a v2 shard without them
(written before 2.1) stays valid and so does one whose writer left them null; values of the wrong type
are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_dir, validate_shard
from tests.shards.conftest import rewrite_table


def test_a_v2_shard_without_the_shot_columns_is_valid(v2_dir: Path) -> None:
    shard = v2_dir / "frames" / "clip_a.parquet"
    rewrite_table(shard, lambda t: t.drop_columns(["shot_index", "shot_cut"]))
    assert "shot_index" not in read_shard(shard).table.column_names
    assert validate_shard(shard) == []
    # the manifest entry holds the old checksum: only that is reported, never the missing columns
    assert all("shot" not in (p.column or "") for p in validate_dir(v2_dir).problems)


def test_null_shot_columns_read_as_unknown(v2_dir: Path) -> None:
    shard = read_shard(v2_dir / "frames" / "clip_a.parquet")  # the test writer leaves them null
    assert shard.table.column("shot_index").null_count == shard.num_frames
    assert (shard.array("shot_index") == -1).all() and not shard.array("shot_cut").any()
    assert validate_dir(v2_dir).problems == []


def test_shot_index_of_the_wrong_type_is_refused(v2_dir: Path) -> None:
    shard = v2_dir / "frames" / "clip_a.parquet"

    def as_float(table: pa.Table) -> pa.Table:
        i = table.column_names.index("shot_index")
        return table.set_column(i, "shot_index", pa.array(np.zeros(table.num_rows), pa.float64()))

    rewrite_table(shard, as_float)
    assert any(p.column == "shot_index" for p in validate_shard(shard))

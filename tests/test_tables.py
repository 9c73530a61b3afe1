"""Typed tables: one type per column wherever a table is read, exact floats, older files readable."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from rlihf_cli.rl.episode_log import EPISODE_LOG
from rlihf_cli.tables import TableSpec

SPEC = TableSpec("test table", (("n", "int64"), ("x", "float64"), ("ok", "bool"), ("later", "Int64")))


def test_values_come_back_with_the_declared_types_and_exact_floats(tmp_path):
    rows = [{"n": 1, "x": 0.1 + 0.2, "ok": True, "later": 4}, {"n": 2, "x": math.pi / 3, "ok": False, "later": None}]
    SPEC.write(tmp_path / "t.csv", rows)
    frame = SPEC.read(tmp_path / "t.csv")
    assert [str(t) for t in frame.dtypes] == ["int64", "float64", "bool", "Int64"]
    assert frame["x"].tolist() == [0.1 + 0.2, math.pi / 3]  # bit for bit, not approximately
    records = SPEC.records(frame)
    assert records[0] == {"n": 1, "x": 0.1 + 0.2, "ok": True, "later": 4} and records[1]["later"] is None
    assert type(records[0]["ok"]) is bool and type(records[0]["n"]) is int


def test_a_column_an_older_file_lacks_reads_back_empty(tmp_path):
    pd.DataFrame({"n": [3], "x": [1.5], "ok": ["True"]}).to_csv(tmp_path / "old.csv", index=False)
    frame = SPEC.read(tmp_path / "old.csv")
    assert frame["later"].isna().all() and frame["ok"].tolist() == [True] and frame["n"].tolist() == [3]


def test_unknown_columns_are_refused(tmp_path):
    with pytest.raises(ValueError, match="not in the table's schema"):
        SPEC.write(tmp_path / "t.csv", [{"n": 1, "x": 1.0, "ok": True, "typo": 2}])
    assert not (tmp_path / "t.csv").exists()


def test_episode_log_reads_rows_written_before_the_grasp_columns(tmp_path):
    old = {name: 0 for name in EPISODE_LOG.names if name not in ("grasp_steps", "max_can_lift", "expert_steps")}
    pd.DataFrame([old | {"success": True, "mean_p_error": float("nan")}]).to_csv(tmp_path / "episodes.csv", index=False)
    (row,) = EPISODE_LOG.records(EPISODE_LOG.read(tmp_path / "episodes.csv"))
    assert row["success"] is True and row["grasp_steps"] is None and row["expert_steps"] is None

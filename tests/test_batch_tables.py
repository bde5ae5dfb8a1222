"""The batch's Parquet columns, built from Arrow buffers (no pandas import), against pa.array."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from shrs._batch_tables import _arrow_column

pa = pytest.importorskip("pyarrow")


@pytest.mark.parametrize("kind, values", [
    ("string", ["", "mesh.ply", "é ü \\xff", "a" * 300, ""]),
    ("int64", [0, -1, 10084, 2**40]),
    ("float64", [0.0, -2.5, 1e-300, math.inf, 7.0]),
    ("bool_", [True, False, False, True, True, False, True, False, True]),
    ("string", []),
    ("string", ["x", None]),
])
def test_columns_equal_pa_array(kind, values):
    arrow_type = getattr(pa, kind)()
    built = _arrow_column(pa, arrow_type, values)
    built.validate(full=True)
    assert built.equals(pa.array(values, type=arrow_type))


def test_nan_stays_a_value_not_a_missing_one():
    built = _arrow_column(pa, pa.float64(), [float("nan"), 1.0])
    assert built.null_count == 0 and math.isnan(built[0].as_py()) and built[1].as_py() == 1.0


def test_a_parquet_table_is_written_without_importing_pandas(tmp_path):
    code = ("import sys; from pathlib import Path; from shrs._batch_tables import _TableWriter; "
            f"w = _TableWriter(Path({str(tmp_path / 't.parquet')!r}), ['path', 'nu', 'resumed'], 'parquet', "
            "{'path': 'string', 'resumed': 'bool_'}); w.write({'path': 'a', 'nu': 0.5, 'resumed': False}); "
            "w.close(); print('pandas' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "t.parquet").to_pylist() == [{"path": "a", "nu": 0.5, "resumed": False}]

"""pandera schemas against the Arrow schemas the store and a study write (one source of truth)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from mpvbench import _schema
from mpvbench.simulate.study import TABLE_SCHEMAS
from mpvbench.validate.schemas import (
    RESULT_SCHEMAS,
    SCHEMAS,
    TEXT,
    arrow_to_pandas,
    validate_frame,
)

#: pandas dtype a schema must state for each Arrow type
_EXPECTED = {
    pa.string(): TEXT,
    pa.float64(): "float64",
    pa.int64(): "Int64",
    pa.int32(): "Int32",
    pa.bool_(): "boolean",
    pa.timestamp("us", tz="UTC"): "datetime64[us, UTC]",
    pa.timestamp("ns", tz="UTC"): "datetime64[ns, UTC]",
    pa.date32(): "datetime64[ns]",
}


def _stated_dtype(column) -> str:
    if column.dtype is None:
        return column.metadata["dtype"]
    return str(column.dtype)


def _compare(arrow: pa.Schema, schema) -> None:
    assert list(schema.columns) == arrow.names, schema.name
    for f in arrow:
        col = schema.columns[f.name]
        assert _stated_dtype(col) == _EXPECTED[f.type], (schema.name, f.name)
        assert col.nullable == f.nullable, (schema.name, f.name)
        assert col.description, (schema.name, f.name)


@pytest.mark.parametrize("table", list(_schema.TABLES))
def test_every_store_table_matches_its_pandera_schema(table):
    _compare(_schema.TABLES[table], SCHEMAS[table])


@pytest.mark.parametrize("table", ["bus", "line", "trafo", "element", "storage"])
def test_every_result_table_matches_its_pandera_schema(table):
    # a study's Arrow schemas do not mark nullability; its per-step tables have no nulls
    arrow = pa.schema([f.with_nullable(False) for f in TABLE_SCHEMAS[table]])
    _compare(arrow, RESULT_SCHEMAS[table])


def _readings(n: int = 6) -> pd.DataFrame:
    ts = pd.date_range("2024-04-01", periods=n, freq="10s", tz="UTC")
    table = pa.table(
        {
            "system_id": pa.array(["a"] * n).dictionary_encode(),
            "ts": pa.array(ts, _schema.UTC_TS),
            "p_w": np.linspace(0, 100, n),
            "e_wh": pa.array([None] * n, pa.float64()),
            "temp_c": np.full(n, 20.0),
            "interval_s": pa.array([None] * n, pa.float64()),
            "n_samples": pa.array([None] * n, pa.int64()),
            "source_format": pa.array(["x"] * n).dictionary_encode(),
            "source_file": pa.array(["f.csv"] * n).dictionary_encode(),
            "source_row": pa.array(range(2, n + 2), pa.int64()),
            "ingest_id": pa.array(["i"] * n).dictionary_encode(),
        }
    )
    return arrow_to_pandas(table)


def test_valid_readings_pass():
    assert validate_frame("readings", _readings()) == []


def test_every_failure_is_reported_with_its_rows():
    """Lazy validation: three planted faults in three columns, all named with their rows."""
    df = _readings(8)
    df.loc[2, "p_w"] = 5e6  # not a plug: W read as mW
    df.loc[5, "p_w"] = np.nan
    df.loc[4, "temp_c"] = 400.0
    df.loc[6, "source_row"] = 0
    df.loc[7, "ts"] = df.loc[3, "ts"]  # out of order and a duplicate key
    found = {(f.column, f.check): f.rows for f in validate_frame("readings", df)}
    assert found[("p_w", "in_range(-10000.0, 10000.0)")] == (2,)
    assert 5 in found[("p_w", "not_nullable")]
    assert found[("temp_c", "in_range(-50.0, 120.0)")] == (4,)
    assert found[("source_row", "greater_than_or_equal_to(1)")] == (6,)
    assert found[("ts", "ts_increasing_per_system_id")] == (7,)
    assert found[("system_id, ts", "multiple_fields_uniqueness")] == (3, 7)


def test_time_order_is_per_system():
    df = _readings(6)
    df["system_id"] = pd.Categorical(["a", "a", "a", "b", "b", "b"])
    df.loc[3:, "ts"] = df.loc[:2, "ts"].to_numpy()  # b starts again at a's first stamp
    assert validate_frame("readings", df) == []


def test_flags_severity_and_order_checked():
    table = pa.table(
        {
            "system_id": ["a", "a"],
            "start": pa.array(
                pd.to_datetime(["2024-04-01 10:00", "2024-04-01 12:00"], utc=True), _schema.UTC_TS
            ),
            "end": pa.array(
                pd.to_datetime(["2024-04-01 11:00", "2024-04-01 11:00"], utc=True), _schema.UTC_TS
            ),
            "check": ["outage", "stuck"],
            "severity": ["warning", "fatal"],
            "detail": [None, "x"],
            "n_readings": [3, 1],
            "validation_id": ["v", "v"],
        },
        schema=_schema.FLAGS,
    )
    found = {(f.column, f.check): f.rows for f in validate_frame("flags", arrow_to_pandas(table))}
    assert found[("severity", "isin(['error', 'warning', 'info'])")] == (1,)
    assert found[("start, end", "start_le_end")] == (1,)

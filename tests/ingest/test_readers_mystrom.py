"""myStrom JSON-lines and CSV readers."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from mpvbench.errors import IngestError
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers.mystrom import read_mystrom_csv, read_mystrom_json
from tests.ingest.test_readers_common import collect, utc

JSONL = (
    "\n".join(
        [
            '{"ts": "2024-05-01T10:00:00Z", "power": 312.4, "Ws": 311.9, "relay": true, "temperature": 24.1}',
            "",
            '{"timestamp": 1714557660, "power": -1.5, "Ws": 0, "relay": true}',
            '{"ts": "2024-05-01T12:02:00", "power": "abc"}',
            "not json at all",
            '{"time": "2024-05-01T12:03:00", "power": 5, "temperature": 20}',
            '{"ts": "2024-05-01T12:04:00+02:00", "Ws": 3}',
            '{"ts": "2024-03-31T02:30:00", "power": 1}',
        ]
    )
    + "\n"
)


@pytest.mark.parametrize("gz", [False, True])
def test_json_values_units_and_rejects(tmp_path, gz):
    p = tmp_path / ("log.jsonl" + (".gz" if gz else ""))
    p.write_bytes(gzip.compress(JSONL.encode()) if gz else JSONL.encode())
    r, rej, n, _ = collect(read_mystrom_json, p, ReadContext(system_id="s1", tz="Europe/Berlin"))
    assert n == 7 and len(r) + len(rej) == n  # 8 lines, one blank
    by_row = r.set_index("source_row")
    assert by_row.loc[1, "ts"] == utc("2024-05-01 10:00") and by_row.loc[1, "p_w"] == 312.4
    assert by_row.loc[1, "temp_c"] == 24.1
    assert by_row.loc[3, "ts"] == utc("2024-05-01 10:01")  # epoch seconds are UTC
    assert by_row.loc[3, "p_w"] == -1.5  # negative power is kept
    assert np.isnan(by_row.loc[3, "e_wh"])  # Ws is a power, never an energy
    assert by_row.loc[6, "ts"] == utc("2024-05-01 10:03")  # naive -> Europe/Berlin (CEST)
    reasons = dict(zip(rej.source_row, rej.reason))
    assert reasons[4] == "field 'power': 'abc' is not a number"
    assert reasons[5].startswith("invalid JSON")
    assert reasons[7] == "field 'power': empty or missing"
    assert "does not exist in Europe/Berlin" in reasons[8]
    assert rej.set_index("source_row").loc[5, "raw"] == "not json at all"
    assert (rej.system_id == "s1").all() and (r.system_id == "s1").all()


def test_json_fast_path_on_many_lines_with_one_bad(tmp_path):
    lines = [f'{{"ts": {1714557600 + i}, "power": {i}.5, "mac": "AABB"}}' for i in range(5000)]
    lines[3333] = '{"ts": 1, "power": [1]}'
    (tmp_path / "x.jsonl").write_text("\n".join(lines) + "\n")
    ctx = ReadContext(systems={"s9": {"device_ids": ["aabb"]}}, chunk_rows=2000)
    r, rej, n, chunks = collect(read_mystrom_json, tmp_path / "x.jsonl", ctx)
    assert len(chunks) >= 2 and n == 5000
    assert rej.source_row.tolist() == [3334]
    assert rej.reason.iloc[0] == "field 'power': [1] is not a number"
    assert (r.system_id == "s9").all()
    assert r.p_w.sum() == pytest.approx(sum(i + 0.5 for i in range(5000)) - 3333.5, abs=1e-6)


def test_json_naive_stamp_without_any_zone_raises(tmp_path):
    (tmp_path / "x.jsonl").write_text('{"ts": "2024-05-01T10:00:00", "power": 1}\n')
    with pytest.raises(IngestError, match="need a time zone"):
        collect(read_mystrom_json, tmp_path / "x.jsonl", ReadContext(system_id="s1"))


def test_json_no_system_raises(tmp_path):
    (tmp_path / "x.jsonl").write_text('{"ts": 1714557600, "power": 1}\n')
    with pytest.raises(IngestError, match="x.jsonl"):
        collect(read_mystrom_json, tmp_path / "x.jsonl", ReadContext())


def test_csv_values_and_rejects(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text(
        "timestamp,power,Ws,relay,temperature\n"
        "2024-05-01T10:00:00Z,312.4,311.9,true,24.1\n"
        "1714557660,300,1,true,\n"
        "2024-05-01T12:02:00,abc,1,true,3\n"
        "1,2\n"
        "yesterday,5,1,true,20\n"
    )
    ctx = ReadContext(system_id="s1", systems={"s1": {"timezone": "Europe/Berlin"}})
    r, rej, n, _ = collect(read_mystrom_csv, p, ctx)
    assert n == 5
    assert r.source_row.tolist() == [2, 3]
    assert r.ts.tolist() == [utc("2024-05-01 10:00"), utc("2024-05-01 10:01")]
    assert r.temp_c.iloc[0] == 24.1 and np.isnan(r.temp_c.iloc[1])
    reasons = dict(zip(rej.source_row, rej.reason))
    assert reasons == {
        4: "field 'power': 'abc' is not a number",
        5: "expected 5 fields, found 2",
        6: "field 'timestamp': 'yesterday' is not a time",
    }


def test_epoch_stamps_in_s_ms_us_and_rejected_value_as_written(tmp_path):
    """Node-RED/JavaScript loggers write milliseconds: the unit is told by magnitude."""
    p = tmp_path / "node-red.jsonl"
    p.write_text(
        '{"ts": 1714557600, "power": 1}\n'
        '{"ts": 1714557600123, "power": 2}\n'  # ms
        '{"ts": 1714557600123456, "power": 3}\n'  # us
        '{"ts": 1.7145576001e9, "power": 4}\n'  # s with a fraction
        '{"ts": 17145579000000000000, "power": 5}\n'  # out of range
    )
    r, rej, n, _ = collect(read_mystrom_json, p, ReadContext(system_id="s"))
    assert n == 5
    assert r.ts.tolist() == [
        utc("2024-05-01 10:00:00"),
        utc("2024-05-01 10:00:00.123"),
        utc("2024-05-01 10:00:00.123456"),
        utc("2024-05-01 10:00:00.1"),
    ]
    assert rej.reason.tolist() == ["field 'ts': '17145579000000000000' is not a time"]
    c = tmp_path / "log.csv"
    c.write_text(
        "timestamp,power,Ws,relay,temperature\n1714557600123,2,1,true,20\n1e30,1,1,true,20\n"
    )
    r, rej, _, _ = collect(read_mystrom_csv, c, ReadContext(system_id="s"))
    assert r.ts.tolist() == [utc("2024-05-01 10:00:00.123")]
    assert rej.reason.tolist() == ["field 'timestamp': '1e30' is not a time"]

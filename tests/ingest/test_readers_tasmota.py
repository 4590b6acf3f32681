"""Tasmota SENSOR telemetry reader."""

from __future__ import annotations

import pytest

from mpvbench.errors import IngestError
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers.tasmota import read_tasmota
from tests.ingest.test_readers_common import collect, utc

LOG = "\n".join(
    [
        'tele/plug-1/SENSOR {"Time": "2024-05-01T12:00:00", "ENERGY": {"TotalStartTime": "2024-01-01T00:00:00", "Total": 12.345, "Yesterday": 1.2, "Today": 0.8, "Power": 312, "Voltage": 231, "Current": 1.35}}',
        'tele/plug-1/STATE {"Time": "2024-05-01T12:00:00", "Uptime": "1T00:00:00"}',
        "tele/plug-1/LWT Online",
        'tele/plug-2/SENSOR {"Time": "2024-10-27T02:30:00", "ENERGY": {"Total": 1, "Power": 300}}',
        'tele/plug-2/SENSOR {"Time": "2024-10-27T02:30:00", "ENERGY": {"Total": 1, "Power": 301}}',
        'tele/plug-1/SENSOR {"Time": "2024-03-31T02:30:00", "ENERGY": {"Total": 12.4, "Power": 300}}',
        'tele/plug-1/SENSOR {"Time": "2024-05-01T12:02:00", "ENERGY": {"Total": 12.4, "Power": "x"}}',
        'tele/plug-9/SENSOR {"Time": "2024-05-01T12:02:00", "ENERGY": {"Total": 12.4, "Power": 1}}',
    ]
)
SYSTEMS = {
    "a": {"device_ids": ["plug-1"], "timezone": "Europe/Berlin"},
    "b": {"device_ids": ["plug-2"], "timezone": "Europe/Berlin"},
}


def test_tasmota(tmp_path):
    p = tmp_path / "mqtt.log"
    p.write_text(LOG)
    r, rej, n, _chunks = collect(read_tasmota, p, ReadContext(systems=SYSTEMS))
    assert n == 8
    by = r.set_index("source_row")
    assert by.loc[1, "ts"] == utc("2024-05-01 10:00")  # 12:00 CEST
    assert by.loc[1, "p_w"] == 312 and by.loc[1, "e_wh"] == pytest.approx(12345.0, abs=1e-9)
    assert by.loc[1, "system_id"] == "a"
    # fall-back hour twice on plug-2: first is CEST (00:30 UTC), second CET (01:30 UTC)
    assert by.loc[4, "ts"] == utc("2024-10-27 00:30") and by.loc[5, "ts"] == utc("2024-10-27 01:30")
    reasons = dict(zip(rej.source_row, rej.reason))
    assert 2 not in reasons and 3 not in reasons  # STATE and LWT: skipped, not faults
    assert sum(c.rows_skipped for c in _chunks) == 2
    assert "does not exist" in reasons[6]
    assert reasons[7] == "field 'ENERGY.Power': 'x' is not a number"
    assert reasons[8] == "no system for device 'plug-9' (add it to systems.toml device_ids)"


def test_tasmota_bare_json_needs_system(tmp_path):
    p = tmp_path / "bare.jsonl"
    p.write_text('{"Time": "2024-05-01T12:00:00", "ENERGY": {"Total": 1, "Power": 2}}\n')
    with pytest.raises(IngestError, match="bare.jsonl"):
        collect(read_tasmota, p, ReadContext())
    r, _, _, _ = collect(read_tasmota, p, ReadContext(system_id="x", tz="UTC"))
    assert r.ts.tolist() == [utc("2024-05-01 12:00")] and r.e_wh.tolist() == [1000.0]


def test_tasmota_status_messages_are_skipped_not_quarantined(tmp_path):
    """STATE, LWT, INFO1-3, RESULT, UPTIME and cmnd/ lines are counted as skipped rows."""
    lines = [
        "tele/p/LWT Online",
        'tele/p/INFO1 {"Info1":{"Module":"Gosund SP1","Version":"13.1.0(tasmota)"}}',
        'tele/p/INFO2 {"Info2":{"WebServerMode":"Admin","Hostname":"p"}}',
        'tele/p/INFO3 {"Info3":{"RestartReason":"Software/System restart"}}',
        'tele/p/STATE {"Time":"2024-05-01T12:00:00","Uptime":"0T00:00:12","POWER":"ON"}',
        'stat/p/RESULT {"POWER":"ON"}',
        "stat/p/POWER ON",
        "cmnd/p/POWER TOGGLE",
        'tele/p/SENSOR {"Time":"2024-05-01T12:00:00","ENERGY":{"Total":1.5,"Power":300}}',
        "tele/p/SENSOR not json",
    ]
    p = tmp_path / "mqtt.log"
    p.write_text("\n".join(lines) + "\n")
    r, rej, n, chunks = collect(read_tasmota, p, ReadContext(system_id="s", tz="UTC"))
    assert n == 10
    assert sum(c.rows_skipped for c in chunks) == 8
    assert r.source_row.tolist() == [9] and r.p_w.tolist() == [300.0]
    assert rej.source_row.tolist() == [10]

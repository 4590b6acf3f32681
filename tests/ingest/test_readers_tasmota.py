"""Tasmota SENSOR telemetry reader."""

from __future__ import annotations

import pytest

from mpvbench.errors import IngestError
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers.tasmota import read_tasmota
from tests.ingest.test_readers_common import collect, utc

LOG = (
    "\n".join(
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
    + "\n"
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


# Fixtures from the layouts of Tasmota's documentation and its console (MQT: lines), e.g. a
# Sonoff Dual R3 reporting two channels: "ENERGY":{"Total":[0.000,2.910],"Power":[0,412],...}.
DUAL = (
    'tele/dualr3/SENSOR {"Time":"2024-05-01T12:00:00","Switch1":"ON","Switch2":"ON",'
    '"ENERGY":{"TotalStartTime":"2024-01-01T00:00:00","Total":[0.100,2.910],"Yesterday":[0.0,1.5],'
    '"Today":[0.0,1.3],"Period":[0,7],"Power":[12,412],"ApparentPower":[20,415],'
    '"ReactivePower":[16,50],"Factor":[0.6,0.99],"Voltage":230,"Current":[0.087,1.8]}}'
)


@pytest.mark.parametrize(
    "entry, p_w, e_wh",
    [
        ({"channel": 1}, 412.0, 2910.0),
        ({"channels": [0, 1]}, 424.0, 3010.0),
        ({"channel": 0}, 12.0, 100.0),
    ],
)
def test_tasmota_energy_arrays_by_channel(tmp_path, entry, p_w, e_wh):
    p = tmp_path / "dual.log"
    p.write_text(DUAL + "\n")
    systems = {"s": {"device_ids": ["dualr3"], "timezone": "Europe/Berlin", **entry}}
    r, rej, _, _ = collect(read_tasmota, p, ReadContext(systems=systems))
    assert rej.empty and r.ts.tolist() == [utc("2024-05-01 10:00")]
    assert r.p_w.tolist() == [p_w] and r.e_wh.tolist() == [pytest.approx(e_wh)]


def test_tasmota_arrays_without_channel_are_a_config_error(tmp_path):
    from mpvbench.errors import ConfigError

    p = tmp_path / "dual.log"
    p.write_text(DUAL + "\n")
    systems = {"s": {"device_ids": ["dualr3"], "timezone": "Europe/Berlin"}}
    with pytest.raises(ConfigError, match=r"\[systems\.s\].*2 channels.*'channel' or 'channels'"):
        collect(read_tasmota, p, ReadContext(systems=systems))


def test_tasmota_console_capture(tmp_path):
    lines = [
        "12:00:00.012 CMD: Grp 0, Cmd 'STATUS', Idx 10, Len 0, Pld -99, Data ''",
        '12:00:00.034 MQT: stat/plug-1/STATUS10 = {"StatusSNS":{"Time":"2024-05-01T12:00:00",'
        '"ENERGY":{"TotalStartTime":"2024-01-01T00:00:00","Total":12.345,"Yesterday":1.2,'
        '"Today":0.8,"Power":305,"Voltage":231,"Current":1.33}}}',
        '12:00:05.101 MQT: tele/plug-1/STATE = {"Time":"2024-05-01T12:00:05","Uptime":"1T00:00:00"}',
        '12:00:05.120 MQT: tele/plug-1/SENSOR = {"Time":"2024-05-01T12:00:05","ENERGY":'
        '{"Total":12.346,"Power":312,"Voltage":231}}',
        "12:00:06.000 WIF: Checking connection...",
        '12:00:10.100 MQT: tele/plug-1/SENSOR = {"Time":"2024-05-01T12:00:10","DS18B20":{"Temperature":21.5}}',
    ]
    p = tmp_path / "console.txt"
    p.write_text("\n".join(lines) + "\n")
    systems = {"a": {"device_ids": ["plug-1"], "timezone": "Europe/Berlin"}}
    r, rej, n, chunks = collect(read_tasmota, p, ReadContext(systems=systems))
    assert n == 6 and rej.empty and sum(c.rows_skipped for c in chunks) == 4
    assert r.source_row.tolist() == [2, 4]
    assert r.ts.tolist() == [utc("2024-05-01 10:00:00"), utc("2024-05-01 10:00:05")]
    assert r.p_w.tolist() == [305.0, 312.0]
    assert r.e_wh.tolist() == [pytest.approx(12345.0), pytest.approx(12346.0)]
    assert (r.system_id == "a").all()


def test_tasmota_export_active_with_invert_power(tmp_path):
    p = tmp_path / "bidir.log"
    p.write_text(
        'tele/pv/SENSOR {"Time":"2024-05-01T12:00:00","ENERGY":{"Total":0.5,"ExportActive":40.25,'
        '"Power":-380}}\n'
    )
    systems = {"s": {"device_ids": ["pv"], "timezone": "UTC", "invert_power": True}}
    r, _, _, _ = collect(read_tasmota, p, ReadContext(systems=systems))
    assert r.p_w.tolist() == [-380.0] and r.e_wh.tolist() == [pytest.approx(40250.0)]

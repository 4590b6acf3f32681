# ruff: noqa: UP031 (the fixtures are JSON templates: %-formatting keeps their braces readable)
"""Shelly Gen1 and Gen2 readers."""

from __future__ import annotations

import gzip

import pytest

from mpvbench.errors import IngestError
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers.shelly import read_shelly_gen1, read_shelly_gen2
from tests.ingest.test_readers_common import collect, utc

SYSTEMS = {
    "b1": {
        "device_ids": ["A8032AB12345", "shellyplus1pm-a8032ab12345"],
        "timezone": "Europe/Berlin",
    }
}

GEN1 = (
    "\n".join(
        [
            # unixtime 1714557600 = 2024-05-01 10:00 UTC; meters timestamp = 12:00 local wall clock
            '{"mac": "A8032AB12345", "unixtime": 1714557600, "meters": [{"power": 312.4, "is_valid": true, "timestamp": 1714564800, "counters": [1, 2, 3], "total": 600}], "temperature": 41.2, "wifi_sta": {"connected": true}}',
            # no time sync (unixtime 0): local epoch 1714564860 = 12:01 wall clock CEST = 10:01 UTC
            '{"mac": "A8032AB12345", "unixtime": 0, "meters": [{"power": 100, "is_valid": true, "timestamp": 1714564860, "total": 660}]}',
            '{"mac": "A8032AB12345", "unixtime": 1714557720, "meters": [{"power": 100, "is_valid": false, "timestamp": 1714564920, "total": 660}]}',
            '{"mac": "FFFF", "unixtime": 1714557780, "meters": [{"power": 1, "is_valid": true}]}',
            '{"mac": "A8032AB12345", "unixtime": 1714557840, "meters": []}',
            '{"mac": "A8032AB12345", "unixtime": 1714557900, "meters": [{"power": "x"}]}',
        ]
    )
    + "\n"
)


@pytest.mark.parametrize("gz", [False, True])
def test_gen1(tmp_path, gz):
    p = tmp_path / ("status.jsonl" + (".gz" if gz else ""))
    p.write_bytes(gzip.compress(GEN1.encode()) if gz else GEN1.encode())
    r, rej, n, _ = collect(read_shelly_gen1, p, ReadContext(systems=SYSTEMS))
    assert n == 6
    assert r.ts.tolist() == [utc("2024-05-01 10:00"), utc("2024-05-01 10:01")]
    assert r.p_w.tolist() == [312.4, 100.0]
    assert r.e_wh.tolist() == [10.0, 11.0]  # watt-minutes / 60
    assert r.temp_c.iloc[0] == 41.2
    assert (r.system_id == "b1").all()
    reasons = dict(zip(rej.source_row, rej.reason))
    assert reasons[3] == "field 'meters[0].is_valid': false"
    assert reasons[4] == "no system for device 'FFFF' (add it to systems.toml device_ids)"
    assert reasons[5] == "field 'meters': missing or empty"
    assert reasons[6] == "field 'meters[0].power': 'x' is not a number"


def test_gen1_local_epoch_needs_zone(tmp_path):
    p = tmp_path / "s.jsonl"
    p.write_text('{"unixtime": 0, "meters": [{"power": 1, "timestamp": 1714564860}]}\n')
    with pytest.raises(IngestError, match="time zone"):
        collect(read_shelly_gen1, p, ReadContext(system_id="x"))
    r, _, _, _ = collect(read_shelly_gen1, p, ReadContext(system_id="x", tz="Etc/GMT-1"))
    assert r.ts.tolist() == [utc("2024-05-01 11:01")]  # 12:01 wall clock at UTC+1


GEN2 = (
    "\n".join(
        [
            '{"id": 0, "apower": 312.4, "voltage": 231.1, "aenergy": {"total": 12345.6, "by_minute": [1, 2, 3], "minute_ts": 1714557600}, "temperature": {"tC": 41.2, "tF": 106.2}, "ts": 1714557612.5}',
            '{"id": 1, "src": "shellyplus1pm-a8032ab12345", "result": {"id": 0, "apower": 10, "aenergy": {"total": 1.5, "minute_ts": 1714557660}, "temperature": {"tC": 40}}}',
            '{"id": 0, "apower": 7, "ts": "2024-05-01T10:02:00Z"}',
            '{"id": 1, "src": "shellyplus1pm-a8032ab12345", "error": {"code": -105, "message": "x"}}',
            '{"id": 0, "apower": 7}',
        ]
    )
    + "\n"
)


def test_gen2(tmp_path):
    p = tmp_path / "rpc.jsonl"
    p.write_text(GEN2)
    r, rej, n, _ = collect(read_shelly_gen2, p, ReadContext(system_id="b1", systems=SYSTEMS))
    assert n == 5
    by = r.set_index("source_row")
    assert by.loc[1, "ts"] == utc("2024-05-01 10:00:12.5")  # collector ts wins over minute_ts
    assert by.loc[1, "e_wh"] == 12345.6 and by.loc[1, "temp_c"] == 41.2
    assert by.loc[2, "ts"] == utc("2024-05-01 10:01")  # minute_ts fallback, from the envelope
    assert by.loc[2, "p_w"] == 10 and by.loc[2, "e_wh"] == 1.5
    assert by.loc[3, "ts"] == utc("2024-05-01 10:02")
    reasons = dict(zip(rej.source_row, rej.reason))
    assert reasons == {
        4: "RPC error response (code -105: x)",
        5: "fields 'ts' and 'aenergy.minute_ts': missing",
    }


def test_gen2_device_mapping_without_context_system(tmp_path):
    p = tmp_path / "rpc.jsonl"
    p.write_text(GEN2)
    r, rej, _, _ = collect(read_shelly_gen2, p, ReadContext(systems=SYSTEMS))
    assert r.source_row.tolist() == [2]  # only the envelope line names its device
    assert rej.set_index("source_row").loc[1, "reason"].startswith("no system")


# Gen2+ fixtures written from the Shelly API documentation's field layouts
# (shelly-api-docs.shelly.cloud gen2: General/Notifications, Components Switch, PM1, EM1,
# EM1Data, EM, EMData). 1714557600 = 2024-05-01T10:00:00Z.
DEV = "shellyplus1pm-a8032ab12345"
NOTIFY = [
    # 1: full status over the websocket / MQTT events/rpc
    '{"src": "%s", "dst": "user_1", "method": "NotifyFullStatus", "params": {"ts": 1714557600.25, '
    '"switch:0": {"id": 0, "source": "init", "output": true, "apower": 312.4, "voltage": 231.2, '
    '"current": 1.41, "aenergy": {"total": 1200.5, "by_minute": [0, 0, 0], "minute_ts": 1714557600}, '
    '"temperature": {"tC": 41.2, "tF": 106.2}}, "sys": {"mac": "A8032AB12345", "unixtime": 1714557600}}}'
    % DEV,
    # 2: partial update: only apower changed (documented overlay: voltage, aenergy carried)
    '{"src": "%s", "dst": "user_1", "method": "NotifyStatus", "params": {"ts": 1714557610.5, '
    '"switch:0": {"id": 0, "apower": 298.0}}}' % DEV,
    # 3: partial update of aenergy only: power carried from the known status
    '{"src": "%s", "dst": "user_1", "method": "NotifyStatus", "params": {"ts": 1714557660.0, '
    '"switch:0": {"id": 0, "aenergy": {"total": 1205.5, "by_minute": [5000, 0, 0], "minute_ts": 1714557660}}}}'
    % DEV,
    # 4: an event (button): no power -> skipped
    '{"src": "%s", "dst": "user_1", "method": "NotifyEvent", "params": {"ts": 1714557661.0, '
    '"events": [{"component": "input:0", "id": 0, "event": "single_push", "ts": 1714557661.0}]}}'
    % DEV,
    # 5: a status notification of another component (wifi): skipped
    '{"src": "%s", "dst": "user_1", "method": "NotifyStatus", "params": {"ts": 1714557662.0, '
    '"wifi": {"rssi": -60}}}' % DEV,
]


def _toml_systems(**entry):
    return {"b1": {"device_ids": [DEV, "shellypro3em-c8f09e8a1b2c"], **entry}}


def test_gen2_notifications_partial_updates_and_events(tmp_path):
    p = tmp_path / "ws.jsonl"
    p.write_text("\n".join(NOTIFY) + "\n")
    r, rej, n, chunks = collect(read_shelly_gen2, p, ReadContext(systems=_toml_systems()))
    assert n == 5 and rej.empty and sum(c.rows_skipped for c in chunks) == 2
    assert r.source_row.tolist() == [1, 2, 3]
    assert r.ts.tolist() == [
        utc("2024-05-01 10:00:00.25"),
        utc("2024-05-01 10:00:10.5"),
        utc("2024-05-01 10:01:00"),
    ]
    assert r.p_w.tolist() == [312.4, 298.0, 298.0]
    assert r.e_wh.tolist() == [1200.5, 1200.5, 1205.5]
    assert r.temp_c.tolist() == [41.2, 41.2, 41.2]


def test_gen2_mosquitto_sub_lines_and_rpc_envelopes(tmp_path):
    lines = [
        f"{DEV}/online true",
        f"{DEV}/events/rpc " + NOTIFY[0],
        # status topic (MQTT "generic status update"): component from the topic
        f'{DEV}/status/switch:0 {{"id": 0, "apower": 17.5, "aenergy": {{"total": 1300.0, '
        '"minute_ts": 1714557720}, "temperature": {"tC": 39.0}}',
        # RPC response envelope of Shelly.GetStatus, with a collector stamp in milliseconds
        '{"id": 7, "src": "%s", "dst": "logger", "ts": 1714557780000, "result": {"switch:0": '
        '{"id": 0, "apower": 20.0, "aenergy": {"total": 1301.0}}, "sys": {"unixtime": 1714557779}}}'
        % DEV,
        # RPC response of Switch.GetStatus, without a stamp: aenergy.minute_ts
        '{"id": 8, "src": "%s", "result": {"id": 0, "apower": 21.0, "aenergy": {"total": 1302.0, '
        '"minute_ts": 1714557840}}}' % DEV,
        # a collector stamp in microseconds
        '{"id": 9, "src": "%s", "ts": 1714557900000000, "result": {"id": 0, "apower": 22.0}}' % DEV,
        # an epoch out of range: rejected, shown as written
        '{"id": 10, "src": "%s", "ts": 17145579000000000000, "result": {"id": 0, "apower": 1.0}}'
        % DEV,
    ]
    p = tmp_path / "mqtt.log"
    p.write_text("\n".join(lines) + "\n")
    r, rej, n, chunks = collect(read_shelly_gen2, p, ReadContext(systems=_toml_systems()))
    assert n == 7 and sum(c.rows_skipped for c in chunks) == 1
    by = r.set_index("source_row")
    assert by.loc[2, "ts"] == utc("2024-05-01 10:00:00.25") and by.loc[2, "p_w"] == 312.4
    assert by.loc[3, "ts"] == utc("2024-05-01 10:02") and by.loc[3, "e_wh"] == 1300.0
    assert by.loc[4, "ts"] == utc("2024-05-01 10:03") and by.loc[4, "p_w"] == 20.0
    assert by.loc[5, "ts"] == utc("2024-05-01 10:04") and by.loc[5, "e_wh"] == 1302.0
    assert by.loc[6, "ts"] == utc("2024-05-01 10:05") and by.loc[6, "p_w"] == 22.0
    assert rej.reason.tolist() == [
        "field 'ts': '17145579000000000000' is not a time (epoch out of range)"
    ]


PRO3EM = "shellypro3em-c8f09e8a1b2c"
EM_FULL = (
    '{"src": "%s", "method": "NotifyFullStatus", "params": {"ts": 1714557600.0, '
    '"em:0": {"id": 0, "a_current": 1.2, "a_voltage": 230.1, "a_act_power": -250.5, '
    '"b_act_power": 100.0, "c_act_power": 50.25, "total_current": 2.0, "total_act_power": -100.25}, '
    '"emdata:0": {"id": 0, "a_total_act_energy": 900.0, "a_total_act_ret_energy": 4000.0, '
    '"b_total_act_energy": 10.0, "b_total_act_ret_energy": 0.0, "c_total_act_energy": 5.0, '
    '"c_total_act_ret_energy": 0.0, "total_act": 915.0, "total_act_ret": 4000.0}}}' % PRO3EM
)
PROEM = (
    '{"id": 3, "src": "%s", "result": {"ts": 1714557600, "em1:0": {"id": 0, "current": 0.02, '
    '"voltage": 224.6, "act_power": 0.0, "aprt_power": 4.6, "pf": 0.0, "freq": 50.0}, '
    '"em1:1": {"id": 1, "current": 1.78, "voltage": 224.6, "act_power": -380.3}, '
    '"em1data:0": {"id": 0, "total_act_energy": 0.0, "total_act_ret_energy": 0.0}, '
    '"em1data:1": {"id": 1, "total_act_energy": 6644.9, "total_act_ret_energy": 2595.26}, '
    '"sys": {"unixtime": 1714557600}}}' % DEV
)


@pytest.mark.parametrize(
    "entry, p_w, e_wh",
    [
        ({}, -100.25, 915.0),  # default: the meter's total
        ({"channel": "a"}, -250.5, 900.0),  # phase a
        ({"channel": "a", "invert_power": True}, -250.5, 4000.0),  # returned energy of phase a
        ({"channels": ["b", "c"]}, 150.25, 15.0),  # phases summed
        ({"invert_power": True}, -100.25, 4000.0),  # total returned energy
    ],
)
def test_gen2_pro3em_phases_and_returned_energy(tmp_path, entry, p_w, e_wh):
    p = tmp_path / "em.jsonl"
    p.write_text(EM_FULL + "\n")
    r, rej, _, _ = collect(read_shelly_gen2, p, ReadContext(systems=_toml_systems(**entry)))
    assert rej.empty and r.ts.tolist() == [utc("2024-05-01 10:00")]
    assert r.p_w.tolist() == [p_w] and r.e_wh.tolist() == [pytest.approx(e_wh)]


@pytest.mark.parametrize(
    "entry, p_w, e_wh",
    [
        ({"channel": 1}, -380.3, 6644.9),
        ({"channel": 1, "invert_power": True}, -380.3, 2595.26),  # PV plug: generation counter
        ({"channels": [0, 1]}, -380.3, 6644.9),
        ({}, 0.0, 0.0),  # default channel 0
    ],
)
def test_gen2_pro_em_channels(tmp_path, entry, p_w, e_wh):
    p = tmp_path / "proem.jsonl"
    p.write_text(PROEM + "\n")
    r, rej, _, _ = collect(read_shelly_gen2, p, ReadContext(systems=_toml_systems(**entry)))
    assert rej.empty and r.ts.tolist() == [utc("2024-05-01 10:00")]
    assert r.p_w.tolist() == [p_w] and r.e_wh.tolist() == [pytest.approx(e_wh)]


def test_gen2_pm1_and_switch_channels(tmp_path):
    lines = [
        # PM Mini Gen3: pm1:0 with returned energy
        '{"src": "shellypmminig3-84fce63e0a1b", "method": "NotifyFullStatus", "params": {"ts": 1714557600, '
        '"pm1:0": {"id": 0, "voltage": 229.8, "current": 2.1, "apower": -480.2, "freq": 50.0, '
        '"aenergy": {"total": 120.0, "minute_ts": 1714557600}, '
        '"ret_aenergy": {"total": 5300.4, "minute_ts": 1714557600}}}}',
        # Plus 2PM: switch:1 is the PV channel
        '{"src": "shellyplus2pm-a0b1c2d3e4f5", "method": "NotifyFullStatus", "params": {"ts": 1714557600, '
        '"switch:0": {"id": 0, "apower": 5.0, "aenergy": {"total": 1.0}}, '
        '"switch:1": {"id": 1, "apower": 410.0, "aenergy": {"total": 777.0}, "temperature": {"tC": 50.0}}}}',
        # update of switch:0 only: not the PV channel's, skipped
        '{"src": "shellyplus2pm-a0b1c2d3e4f5", "method": "NotifyStatus", "params": {"ts": 1714557610, '
        '"switch:0": {"id": 0, "apower": 6.0}}}',
    ]
    systems = {
        "pm": {"device_ids": ["shellypmminig3-84fce63e0a1b"], "invert_power": True},
        "p2": {"device_ids": ["shellyplus2pm-a0b1c2d3e4f5"], "channel": 1},
    }
    p = tmp_path / "mix.jsonl"
    p.write_text("\n".join(lines) + "\n")
    r, rej, n, chunks = collect(read_shelly_gen2, p, ReadContext(systems=systems))
    assert rej.empty and sum(c.rows_skipped for c in chunks) == 1
    by = r.set_index("source_row")
    assert by.loc[1, "system_id"] == "pm" and by.loc[1, "e_wh"] == 5300.4
    assert by.loc[2, "system_id"] == "p2" and by.loc[2, "p_w"] == 410.0
    assert by.loc[2, "e_wh"] == 777.0 and by.loc[2, "temp_c"] == 50.0

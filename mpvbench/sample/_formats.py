"""Vendor formats: one function per raw format turning sampled values into lines.

Each renderer holds a template and one pre-formatted string per field and record, so that a
corrupt variant of a record is the same template with one field replaced.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd


def fixed(x: np.ndarray, decimals: int) -> list[str]:
    """Fixed-precision text of ``x`` (never ``-0.00``)."""
    x = np.round(np.asarray(x, dtype=float), decimals) + 0.0
    return np.char.mod(f"%.{decimals}f", x).tolist()


def integers(x: np.ndarray) -> list[str]:
    return np.char.mod("%d", np.asarray(x, dtype=np.int64)).tolist()


def iso_utc(t: np.ndarray, *, ms: bool = False) -> list[str]:
    """ISO-8601 UTC text with ``Z`` of epoch seconds ``t`` (seconds or milliseconds)."""
    t_ms = np.round(np.asarray(t, dtype=float) * 1000.0).astype(np.int64)
    if ms:
        out = np.datetime_as_string(t_ms.astype("datetime64[ms]"), unit="ms")
    else:
        out = np.datetime_as_string((t_ms // 1000).astype("datetime64[s]"), unit="s")
    return np.char.add(out, "Z").tolist()


def iso_local(t: np.ndarray, tz: str) -> list[str]:
    """Local wall-clock ISO text without offset (Tasmota ``Time``)."""
    stamps = pd.to_datetime(np.floor(np.asarray(t, dtype=float)), unit="s", utc=True)
    return stamps.tz_convert(tz).strftime("%Y-%m-%dT%H:%M:%S").tolist()


def local_epoch(t: np.ndarray, tz: str) -> np.ndarray:
    """Seconds since the epoch of the local wall clock (Shelly Gen1 ``timestamp``)."""
    t_int = np.floor(np.asarray(t, dtype=float)).astype(np.int64)
    stamps = pd.to_datetime(t_int, unit="s", utc=True)
    offset = stamps.tz_convert(tz).tz_localize(None) - stamps.tz_localize(None)
    return t_int + (offset // pd.Timedelta("1s")).to_numpy()


@dataclass
class Renderer:
    template: str
    fields: dict[str, list[str]]

    def __len__(self) -> int:
        return len(next(iter(self.fields.values())))

    def line(self, i: int, **override: str) -> str:
        values = {k: v[i] for k, v in self.fields.items()}
        values.update(override)
        return self.template.format_map(values)

    def all(self) -> list[str]:
        names = list(self.fields)
        columns = [self.fields[k] for k in names]
        template = self.template
        return [template.format_map(dict(zip(names, row))) for row in zip(*columns)]


MYSTROM_JSON = (
    '{{"ts": "{ts}", "power": {power}, "Ws": {ws}, "relay": true, "temperature": {temp}}}'
)
MYSTROM_CSV_HEADER = "timestamp,power,Ws,relay,temperature"
MYSTROM_CSV = "{ts},{power},{ws},true,{temp}"
SHELLY_GEN1 = (
    '{{"mac": "{mac}", "unixtime": {unixtime}, "meters": [{{"power": {power}, "is_valid": '
    '{valid}, "timestamp": {local}, "counters": [{c0}, {c1}, {c2}], "total": {total}}}], '
    '"temperature": {temp}}}'
)
SHELLY_GEN2 = (
    '{{"id": {rid}, "src": "{src}", "result": {{"id": 0, "source": "timer", "output": true, '
    '"apower": {power}, "voltage": {voltage}, "current": {current}, "aenergy": {{"total": '
    '{total}, "by_minute": [{b0}, {b1}, {b2}], "minute_ts": {minute_ts}}}, "temperature": '
    '{{"tC": {tc}, "tF": {tf}}}}}, "ts": {ts}}}'
)
#: Shelly Plus Plug S ``Switch.GetStatus`` as the device answers it (compact JSON): the Switch
#: component's documented status (Shelly API docs, Gen2 Components: Switch): ``apower`` [W]
#: (consumption positive), ``aenergy`` / ``ret_aenergy`` (``total`` [Wh], ``by_minute`` [mWh]
#: of the last three complete minutes, ``minute_ts`` the first second of the last of them)
SHELLY_SWITCH_STATUS = (
    '{{"id":0,"source":"init","output":true,"apower":{apower},"voltage":{voltage},'
    '"current":{current},"aenergy":{{"total":{a_total},"by_minute":[{a0},{a1},{a2}],'
    '"minute_ts":{minute_ts}}},"ret_aenergy":{{"total":{r_total},"by_minute":[{r0},{r1},{r2}],'
    '"minute_ts":{minute_ts}}},"temperature":{{"tC":{tc},"tF":{tf}}}}}'
)
#: the same status in an RPC response frame, with the collector's own stamp ``ts``
SHELLY_SWITCH_RPC = '{{"id":{rid},"src":"{src}","result":' + SHELLY_SWITCH_STATUS + ',"ts":{ts}}}'
#: what ``curl -sS`` prints (into the log, with ``2>&1``) when the plug does not answer
CURL_TIMEOUT = (
    "curl: (28) Failed to connect to 192.168.178.57 port 80 after 3002 ms: Timeout was reached"
)
TASMOTA_SENSOR = (
    'tele/{topic}/SENSOR {{"Time":"{time}","ENERGY":{{"TotalStartTime":"{tst}","Total":{total},'
    '"Yesterday":{yday},"Today":{today},"Period":{period},"Power":{power},'
    '"ApparentPower":{apparent},"ReactivePower":{reactive},"Factor":{factor},'
    '"Voltage":{voltage},"Current":{current}}}}}'
)
TASMOTA_STATE = (
    'tele/{topic}/STATE {{"Time":"{time}","Uptime":"{uptime}","UptimeSec":{uptime_s},'
    '"Heap":{heap},"SleepMode":"Dynamic","Sleep":50,"LoadAvg":19,"MqttCount":1,"POWER":"ON",'
    '"Wifi":{{"AP":1,"SSId":"balkon","BSSId":"{bssid}","Channel":6,"Mode":"11n","RSSI":{rssi},'
    '"Signal":{signal},"LinkCount":1,"Downtime":"0T00:00:04"}}}}'
)
HA_HEADER = "entity_id,state,last_changed"
HA_ROW = "{entity},{state},{ts}"

#: lines a broken logger or a half-written file leaves behind
GARBAGE = (
    "\ufffd\ufffd\ufffd\x1b[0m wifi: reconnecting (reason 201)",
    "<html><head><title>502 Bad Gateway</title></head></html>",
    "#### logger restarted ####",
    "null",
)


def uptime_text(seconds: int) -> str:
    """Tasmota ``Uptime``: ``<days>T<hh>:<mm>:<ss>``."""
    d, rem = divmod(int(seconds), 86400)
    h, rem = divmod(rem, 3600)
    m, s = divmod(rem, 60)
    return f"{d}T{h:02d}:{m:02d}:{s:02d}"

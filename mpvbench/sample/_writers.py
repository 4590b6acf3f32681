"""One writer per raw format: a system's truth into the lines of its log files."""

from __future__ import annotations

import numpy as np
import pandas as pd

from mpvbench.sample import _cases as K
from mpvbench.sample import _formats as F
from mpvbench.sample import _quality as Q
from mpvbench.sample._context import (
    _corrupt,
    _Ctx,
    _drop,
    _dst_faults,
    _duplicates,
    _lines,
    _minute_energy,
    _outage,
    _standard_drops,
)
from mpvbench.sample._lines import Fault, LineFile
from mpvbench.sample._plugs import write_collector, write_polled


def _write_mystrom_json(ctx: _Ctx) -> list[LineFile]:
    sid = ctx.spec.system_id
    idx = ctx.sample_index(1)
    t = ctx.epoch[idx] + ctx.rng.integers(0, 3, len(idx))  # poll jitter, whole seconds
    t = np.asarray(t, dtype=float)
    fid_dup, dup_t = Q.duplicate_stamps(ctx, f"{sid}/", ctx.qrng, t)
    Q.commissioned(ctx, f"{sid}/")
    fid_neg, n0, n1 = Q.negative(ctx, f"{sid}/", ctx.qrng)
    p = ctx.measured(2)
    ws = ctx.truth.p_ac_w * (1.0 + 0.002 * ctx.rng.standard_normal(len(p)))
    ws = np.where(p > 0, np.clip(ws, 0.0, None), p)
    temp = ctx.truth.temp_plug_c + 4.0  # the relay sits next to the sensor: it reads high
    months = pd.to_datetime(t, unit="s", utc=True).strftime("%Y-%m").to_numpy()
    names = {m: f"{sid}/mystrom-{m}.jsonl" for m in sorted(set(months.tolist()))}
    first = min(names)
    names[first] += ".gz"  # the older month was compressed by log rotation
    for fid, t_fault in ((fid_dup, dup_t[0]), (fid_neg, n0)):
        ctx.log.faults[fid].file = names[
            pd.Timestamp(t_fault, unit="s", tz="UTC").strftime("%Y-%m")
        ]
    keep_all = np.ones(len(idx), dtype=bool)
    for hours, dur, why in (
        ((8.0, 15.0), 60.0 * int(ctx.rng.integers(4, 25)), "minutes"),
        ((9.0, 12.0), 3600.0 * float(ctx.rng.uniform(1.5, 4.0)), "hours"),
    ):
        t0, t1 = ctx.window(ctx.take_day(), *hours, dur)
        month = pd.Timestamp(t0, unit="s", tz="UTC").strftime("%Y-%m")
        _drop(ctx, names[month], t, keep_all, t0, t1, f"no samples logged (gap of {why})")
    files = []
    for j, month in enumerate(sorted(names)):
        rel = names[month]
        sel = months == month
        tt = t[sel]
        keep = keep_all[sel]
        ii = idx[sel][keep]
        r = F.Renderer(
            F.MYSTROM_JSON,
            {
                "ts": F.iso_utc(tt[keep]),
                "power": F.fixed(p[ii], 2),
                "ws": F.fixed(ws[ii], 2),
                "temp": F.fixed(temp[ii], 2),
            },
        )
        lf = LineFile(rel, sid, compress=rel.endswith(".gz"), lines=_lines(r, tt[keep]))
        lf.tag_window(n0, n1, fid_neg)
        Q.tag_stamps(lf, fid_dup, dup_t)
        if j == 0:
            _corrupt(
                ctx,
                lf,
                r,
                [
                    ("truncated JSON (write interrupted)", {"__truncate__": 0.6}),
                    ("truncated JSON (write interrupted)", {"__truncate__": 0.35}),
                    ('power is not a number: "n/a"', {"power": '"n/a"'}),
                    ("garbage line", {"__garbage__": ""}),
                ],
            )
        else:
            _corrupt(
                ctx,
                lf,
                r,
                [
                    ("unparseable time in 'ts' (hour 25)", {"ts": "2024-04-31T25:61:07Z"}),
                    ('empty power field: "power": ""', {"power": '""'}),
                    ("garbage line", {"__garbage__": ""}),
                ],
            )
        _duplicates(ctx, lf, 3)
        files.append(lf)
    K.tag_clipping(ctx, files)
    return files


def _write_mystrom_csv(ctx: _Ctx) -> list[LineFile]:
    sid = ctx.spec.system_id
    rel = f"{sid}/mystrom-log.csv"
    idx = ctx.sample_index(0)
    t = ctx.epoch[idx].astype(float)
    keep = np.ones(len(idx), dtype=bool)
    _standard_drops(ctx, rel, t, keep)
    fid_night, g0, g1 = Q.night(ctx, rel, ctx.qrng)
    gaps = Q.dst_gap(ctx, rel, t, keep)
    p = ctx.measured(2)
    ws = np.where(
        p > 0, np.clip(ctx.truth.p_ac_w * (1 + 0.002 * ctx.rng.standard_normal(len(p))), 0, None), p
    )
    temp = ctx.truth.temp_plug_c + 4.0
    fid_temp, s0, s1 = Q.sensor_offline(ctx, rel, ctx.qrng, temp)
    p_s, ws_s = p[idx].copy(), ws[idx].copy()
    # stuck value: the meter freezes its power reading for hours (temperature still updates)
    d = ctx.take_day(prefer=("clear", "mixed"))
    t0, t1 = ctx.window(d, 10.0, 11.5, 3600.0 * float(ctx.rng.uniform(2.5, 4.0)))
    stuck = (t >= t0) & (t < t1)
    first = int(np.argmax(stuck))
    if p_s[first] <= 1.0:  # keep the frozen value non-zero
        p_s[first], ws_s[first] = 48.31, 48.2
    p_s[stuck], ws_s[stuck] = p_s[first], ws_s[first]
    fid_stuck = ctx.log.add(
        Fault(
            "stuck_value",
            sid,
            rel,
            f"power frozen at {p_s[first]:.2f} W (Ws too) while temperature updates",
            t0,
            t1,
        )
    )
    r = F.Renderer(
        F.MYSTROM_CSV,
        {
            "ts": F.iso_utc(t[keep]),
            "power": F.fixed(p_s[keep], 2),
            "ws": F.fixed(ws_s[keep], 2),
            "temp": F.fixed(temp[idx][keep], 2),
        },
    )
    lf = LineFile(rel, sid, header=F.MYSTROM_CSV_HEADER, lines=_lines(r, t[keep]))
    lf.tag_window(t0, t1, fid_stuck)
    lf.tag_window(g0, g1, fid_night)
    lf.tag_window(s0, s1, fid_temp)
    for fid_gap, t_gap in gaps:
        Q.tag_gap(lf, fid_gap, t_gap)
    _corrupt(
        ctx,
        lf,
        r,
        [
            ("empty power field", {"power": ""}),
            ("empty power field", {"power": ""}),
            ("power is not a number: 'abc'", {"power": "abc"}),
            ("unparseable timestamp", {"ts": "2024-03-27 25:61:07"}),
            ("truncated line (inside the timestamp)", {"__truncate__": 0.2}),
            ("garbage line", {"__garbage__": ""}),
        ],
    )
    _duplicates(ctx, lf, 4)
    K.tag_clipping(ctx, [lf])
    return [lf]


def _write_shelly_gen1(ctx: _Ctx) -> list[LineFile]:
    sid = ctx.spec.system_id
    rel = f"{sid}/shelly-gen1-status.jsonl"
    idx = ctx.sample_index(0)
    t = np.asarray(ctx.epoch[idx], dtype=float) + 7.0
    keep = np.ones(len(idx), dtype=bool)
    _standard_drops(ctx, rel, t, keep)
    spiked = Q.spikes(ctx, rel, ctx.qrng)
    fid_irr, r0, r1 = Q.irregular(ctx, rel, ctx.qrng, t)
    p = ctx.measured(2)
    e_cum = ctx.e_cum_wh() + float(ctx.rng.uniform(2e4, 9e4))  # lifetime counter [Wh]
    _, counters = _minute_energy(ctx, idx, e_cum, 60.0)  # watt-minutes
    total_wh = e_cum[idx + 1]  # the counter each sample reports [Wh]
    reset = low = None
    if "counter_reset" in ctx.spec.cases:
        reset = K.counter_reset(ctx, rel, t, keep, total_wh)
    if "energy_mismatch" in ctx.spec.cases:
        low = K.power_reads_low(ctx, rel, p)
    mac = "".join(f"{b:02X}" for b in ctx.rng.integers(0, 256, 6))
    idx_k, t_k = idx[keep], t[keep]
    unixtime = np.floor(t_k).astype(np.int64)
    r = F.Renderer(
        F.SHELLY_GEN1,
        {
            "mac": [mac] * len(idx_k),
            "unixtime": F.integers(unixtime),
            "power": F.fixed(p[idx_k], 2),
            "valid": ["true"] * len(idx_k),
            "local": F.integers(F.local_epoch(t_k, ctx.site.timezone)),
            "c0": F.fixed(counters[0][keep], 3),
            "c1": F.fixed(counters[1][keep], 3),
            "c2": F.fixed(counters[2][keep], 3),
            "total": F.integers(np.floor(total_wh[keep] * 60.0)),
            "temp": F.fixed(ctx.truth.temp_plug_c[idx_k] + 6.0, 2),
        },
    )
    lf = LineFile(rel, sid, lines=_lines(r, t_k))
    for fid_spike, (w0, w1) in spiked:
        lf.tag_window(w0, w1, fid_spike)
    lf.tag_window(r0, r1, fid_irr)
    if reset is not None:
        fid_reset, t_first = reset
        lf.tag_window(t_first, t_first + 1e-3, fid_reset)
    if low is not None:
        lf.tag_window(low[1], low[2], low[0])
    ctx.device_ids = [mac]
    _dst_faults(ctx, lf, "meters[0].timestamp")
    _corrupt(
        ctx,
        lf,
        r,
        [
            ("truncated JSON (write interrupted)", {"__truncate__": 0.5}),
            ("truncated JSON (write interrupted)", {"__truncate__": 0.8}),
            ('meters[0].power is not a number: "--"', {"power": '"--"'}),
            ("meters[0].is_valid is false (the meter flags its own reading)", {"valid": "false"}),
            ("garbage line", {"__garbage__": ""}),
        ],
    )
    _duplicates(ctx, lf, 3)
    K.tag_clipping(ctx, [lf])
    return [lf]


def _write_shelly_gen2(ctx: _Ctx) -> list[LineFile]:
    sid = ctx.spec.system_id
    rel = f"{sid}/shelly-gen2-switch.jsonl"
    # outage day first (it changes the truth the counters integrate)
    d = ctx.take_day()
    o0, o1 = ctx.day_epoch(d)
    fid_outage = _outage(ctx, rel, o0, o1)
    idx = ctx.sample_index(3)
    t = ctx.epoch[idx] + ctx.rng.uniform(0.05, 0.95, len(idx))
    keep = np.ones(len(idx), dtype=bool)
    _standard_drops(ctx, rel, t, keep)
    # clock jump: +1 h for a stretch, then the device is offline for 90 min and resyncs
    d = ctx.take_day()
    j0, j1 = ctx.window(d, 9.0, 11.0, 3600.0 * float(ctx.rng.uniform(3.0, 5.0)))
    shift = np.where((t >= j0) & (t < j1), 3600.0, 0.0)
    fid_jump = ctx.log.add(
        Fault(
            "clock_jump",
            sid,
            rel,
            "the device clock ran 3600 s ahead: 'ts' and 'minute_ts' of these lines are +1 h; "
            "start/end give the true UTC span",
            j0,
            j1,
        )
    )
    _drop(ctx, rel, t, keep, j1, j1 + 5400.0, "device offline after the clock jump, resyncs")
    p = ctx.measured(1)
    e_cum = ctx.e_cum_wh() + float(ctx.rng.uniform(1e5, 4e5))
    m, by_min = _minute_energy(ctx, idx, e_cum, 1000.0)  # mWh
    minute_ts = ctx.epoch[m] - 60 + shift
    ik, tk = idx[keep], t[keep]
    v = ctx.truth.voltage_v[ik]
    src = "shellyplus1pm-" + "".join(f"{b:02x}" for b in ctx.rng.integers(0, 256, 6))
    tc = ctx.truth.temp_plug_c[ik] + 12.0  # relay board temperature
    r = F.Renderer(
        F.SHELLY_GEN2,
        {
            "rid": F.integers(np.arange(1, len(ik) + 1)),
            "src": [src] * len(ik),
            "power": F.fixed(p[ik], 1),
            "voltage": F.fixed(v, 1),
            "current": F.fixed(np.abs(p[ik]) / v, 3),
            "total": F.fixed(e_cum[ik + 1], 3),
            "b0": F.fixed(by_min[0][keep], 3),
            "b1": F.fixed(by_min[1][keep], 3),
            "b2": F.fixed(by_min[2][keep], 3),
            "minute_ts": F.integers(minute_ts[keep]),
            "tc": F.fixed(tc, 1),
            "tf": F.fixed(tc * 9.0 / 5.0 + 32.0, 1),
            "ts": F.fixed(tk + shift[keep], 2),
        },
    )
    lf = LineFile(rel, sid, lines=_lines(r, tk))
    lf.tag_window(o0, o1, fid_outage)
    lf.tag_window(j0, j1, fid_jump)
    ctx.device_ids = [src]
    _corrupt(
        ctx,
        lf,
        r,
        [
            ("truncated JSON (write interrupted)", {"__truncate__": 0.55}),
            ("result.apower is not a number: null", {"power": "null"}),
            ("garbage line", {"__garbage__": ""}),
        ],
    )
    _duplicates(ctx, lf, 3)
    K.tag_clipping(ctx, [lf])
    return [lf]


def _write_tasmota(ctx: _Ctx) -> list[LineFile]:
    sid = ctx.spec.system_id
    rel = f"{sid}/tasmota-mqtt.log"
    tz = ctx.site.timezone
    idx = ctx.sample_index(0)
    t = ctx.epoch[idx].astype(float)
    keep = np.ones(len(idx), dtype=bool)
    _standard_drops(ctx, rel, t, keep)
    if "decommissioned" in ctx.spec.cases:
        Q.decommissioned(ctx, rel)
    p = np.round(ctx.measured(0))
    if "hard_limit" in ctx.spec.cases:
        # the inverter holds its rating exactly, and the whole-watt meter logs one value
        p = np.where(ctx.truth.p_ac_w >= ctx.spec.ac_power_w - 1e-6, ctx.spec.ac_power_w, p)
    e_cum = ctx.e_cum_wh()
    e0_kwh = float(np.round(ctx.rng.uniform(80.0, 400.0), 3))
    day = ctx.weather.day_index[idx]
    e_midnight = e_cum[ctx.day_starts[:-1]]
    yday0 = float(ctx.rng.uniform(0.5, 3.0)) * 1000.0
    yesterday = np.where(day > 0, e_midnight[day] - e_midnight[np.maximum(day - 1, 0)], yday0)
    today = e_cum[idx + 1] - e_midnight[day]
    period = np.diff(np.concatenate([[e_cum[idx[0]]], e_cum[idx + 1]]))
    v = ctx.truth.voltage_v[idx]
    factor = np.where(p > 0, 0.98, 0.0)  # per simulation step, like p
    ik = np.where(keep)[0]
    topic = "tasmota_" + "".join(f"{b:02X}" for b in ctx.rng.integers(0, 256, 3))
    n = len(ik)
    r = F.Renderer(
        F.TASMOTA_SENSOR,
        {
            "topic": [topic] * n,
            "time": F.iso_local(t[ik], tz),
            "tst": ["2023-06-14T11:02:47"] * n,
            "total": F.fixed(e0_kwh + e_cum[idx[ik] + 1] / 1000.0, 3),
            "yday": F.fixed(yesterday[ik] / 1000.0, 3),
            "today": F.fixed(today[ik] / 1000.0, 3),
            "period": F.integers(np.round(period[ik])),
            "power": F.integers(p[idx[ik]]),
            "apparent": F.integers(np.round(p[idx[ik]] / 0.98)),
            "reactive": F.integers(np.round(p[idx[ik]] * 0.2)),
            "factor": F.fixed(factor[idx[ik]], 2),
            "voltage": F.integers(np.round(v[ik])),
            "current": F.fixed(np.abs(p[idx[ik]]) / v[ik], 3),
        },
    )
    lf = LineFile(rel, sid, lines=_lines(r, t[ik]))
    ctx.device_ids = [topic]
    _dst_faults(ctx, lf, "Time")
    # STATE telemetry every 10 minutes: well-formed, but not a reading
    boot = float(ctx.epoch[0]) - float(ctx.rng.uniform(3600.0, 86400.0 * 20))
    pos = [i for i, x in enumerate(lf.lines) if int(x.t - ctx.epoch[0]) // 60 % 10 == 0]
    state_lines = []
    for i in pos:
        tt = lf.lines[i].t
        state_lines.append(
            (
                i,
                F.TASMOTA_STATE.format(
                    topic=topic,
                    time=r.fields["time"][lf.lines[i].rec],
                    uptime=F.uptime_text(tt - boot),
                    uptime_s=int(tt - boot),
                    heap=25 + int(ctx.rng.integers(0, 4)),
                    bssid="3C:A6:2F:1E:44:90",
                    rssi=(rssi := int(ctx.rng.integers(52, 78))),
                    signal=rssi // 2 - 100,
                ),
                tt,
            )
        )
    for i, text, tt in reversed(state_lines):
        lf.insert(i, text, "non_reading", None, tt)
    # a reading stamped inside the spring-forward gap: that local time does not exist
    for t_dst in ctx.dst_utc:
        after = next(
            (
                i
                for i, x in enumerate(lf.lines)
                if x.kind == "good" and x.t >= t_dst and x.t - t_dst > 60
            ),
            None,
        )
        local_before = pd.Timestamp(t_dst - 1, unit="s", tz="UTC").tz_convert(tz)
        local_after = pd.Timestamp(t_dst, unit="s", tz="UTC").tz_convert(tz)
        if after is None or local_after.utcoffset() <= local_before.utcoffset():
            continue  # only a spring-forward change has nonexistent wall times
        gap_time = (local_after.tz_localize(None) - pd.Timedelta(minutes=30)).strftime(
            "%Y-%m-%dT%H:%M:%S"
        )
        rec = lf.lines[after].rec
        fid = ctx.log.add(
            Fault(
                "corrupt_line",
                sid,
                rel,
                f"Time {gap_time} does not exist in {tz} (spring-forward gap): reject",
            )
        )
        lf.insert(after, r.line(rec, time=gap_time), "corrupt", fid, float(t_dst))
    _corrupt(
        ctx,
        lf,
        r,
        [
            ("truncated JSON (write interrupted)", {"__truncate__": 0.45}),
            ('ENERGY.Power is not a number: "nan"', {"power": '"nan"'}),
        ],
    )
    _duplicates(ctx, lf, 2)
    K.tag_clipping(ctx, [lf])
    return [lf]


def _write_homeassistant(ctx: _Ctx) -> list[LineFile]:
    sid = ctx.spec.system_id
    rel = f"{sid}/history.csv"
    entity = "sensor.balkon_west_power"
    idx = ctx.sample_index(2)
    t = ctx.epoch[idx] + ctx.rng.uniform(0.0, 0.999, len(idx))
    p = ctx.measured(1)[idx]
    state = ctx.spec.meter_sign * p  # -1: this meter counts generation as negative
    state = np.round(state, 1) + 0.0
    # Home Assistant records a row only when the state changes
    changed = np.concatenate([[True], np.diff(state) != 0])
    keep = changed.copy()
    gaps = []
    for kind, hours, dur in (
        ("unavailable", (7.0, 16.0), 60.0 * float(ctx.rng.integers(10, 45))),
        ("unavailable", (9.0, 14.0), 3600.0 * float(ctx.rng.uniform(1.0, 2.5))),
        ("unavailable", (0.5, 4.0), 60.0 * float(ctx.rng.integers(5, 30))),
        ("unknown", (6.0, 18.0), 120.0),
    ):
        d = ctx.take_day()
        t0, t1 = ctx.window(d, *hours, dur)
        keep &= ~((t >= t0) & (t < t1))
        first_after = min(int(np.searchsorted(t, t1)), len(t) - 1)
        keep[first_after] = True  # the sensor reports its value again when it returns
        gaps.append((kind, t0, t1))
    ik = np.where(keep)[0]
    r = F.Renderer(
        F.HA_ROW,
        {
            "entity": [entity] * len(ik),
            "state": F.fixed(state[ik], 1),
            "ts": F.iso_utc(t[ik], ms=True),
        },
    )
    lf = LineFile(rel, sid, header=F.HA_HEADER, lines=_lines(r, t[ik]))
    for kind, t0, t1 in gaps:
        fid = ctx.log.add(
            Fault(
                "unavailable_state",
                sid,
                rel,
                f"state '{kind}' from start until the next numeric state at end "
                + ("(Home Assistant restart)" if kind == "unknown" else "(plug unreachable)"),
                t0,
                t1,
            )
        )
        at = int(np.searchsorted(np.array([x.t for x in lf.lines]), t0))
        stamp = F.iso_utc(np.array([t0 + 0.123]), ms=True)[0]
        lf.insert(at, f"{entity},{kind},{stamp}", "unavailable", fid, t0 + 0.123)
    ctx.device_ids = [entity]
    _corrupt(
        ctx,
        lf,
        r,
        [
            ("empty state", {"state": ""}),
            ("unparseable last_changed", {"ts": "2024-03-2T25:61:07.000Z"}),
        ],
    )
    _duplicates(ctx, lf, 3)
    K.tag_clipping(ctx, [lf])
    return [lf]


WRITERS = {
    "shelly-plusplug-polled": write_polled,
    "shelly-plusplug-collector": write_collector,
    "mystrom-json": _write_mystrom_json,
    "mystrom-csv": _write_mystrom_csv,
    "shelly-gen1": _write_shelly_gen1,
    "shelly-gen2": _write_shelly_gen2,
    "tasmota": _write_tasmota,
    "homeassistant": _write_homeassistant,
}

"""Generate the synthetic raw dataset: physics, logging, faults, metadata, answer key."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import tomli_w

from mpvbench import __version__
from mpvbench.errors import ConfigError
from mpvbench.sample import _formats as F
from mpvbench.sample import _quality as Q
from mpvbench.sample._fleet import SITES, SYSTEMS, Site, SystemSpec
from mpvbench.sample._lines import Fault, FaultLog, Line, LineFile, write_bytes
from mpvbench.sample._metadata import file_stem, site_markdown, system_markdown
from mpvbench.sample._physics import (
    INVERTER_START_W,
    STEP_S,
    SiteWeather,
    SystemTruth,
    period_times,
    simulate_system,
    simulate_weather,
)

ANSWER_KEY = "answer_key.json"
#: the wide-CSV system whose systems.toml tilt deliberately contradicts its Markdown
CONTRADICTED_SYSTEM = "3a"
TOML_TILT_CONTRADICTION_DEG = 30.0


@dataclass
class SampleSummary:
    """What :func:`generate_sample` wrote.

    Attributes
    ----------
    out_dir : Path
        The folder written.
    seed : int
        Seed of the run.
    start, end : pandas.Timestamp
        Period covered, tz-aware UTC (end exclusive).
    systems : list of str
        System ids.
    files : dict
        Path relative to ``out_dir`` -> size [bytes], every file written.
    n_faults : int
        Number of faults listed in the answer key.
    """

    out_dir: Path
    seed: int
    start: pd.Timestamp
    end: pd.Timestamp
    systems: list[str]
    files: dict[str, int] = field(default_factory=dict)
    n_faults: int = 0

    @property
    def total_bytes(self) -> int:
        return sum(self.files.values())

    def __str__(self) -> str:
        lines = [
            f"Wrote {len(self.files)} files ({self.total_bytes / 1e6:.1f} MB) to {self.out_dir}",
            f"  seed {self.seed}, {self.start:%Y-%m-%d %H:%M} to {self.end:%Y-%m-%d %H:%M} UTC",
            f"  {len(self.systems)} systems: {', '.join(self.systems)}",
            f"  {self.n_faults} injected faults listed in {ANSWER_KEY}",
        ]
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# helpers


def _epoch_s(times: pd.DatetimeIndex) -> np.ndarray:
    return (times - pd.Timestamp("1970-01-01", tz="UTC")) // pd.Timedelta("1s")


def _iso(t: float) -> str:
    return pd.Timestamp(t, unit="s", tz="UTC").strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass
class _Ctx:
    """Everything a system writer needs."""

    spec: SystemSpec
    site: Site
    weather: SiteWeather
    truth: SystemTruth
    epoch: np.ndarray  # UTC epoch [s] of the simulation steps
    rng: np.random.Generator
    log: FaultLog
    fault_days: list[int]  # local day numbers free for multi-hour faults, in random order
    day_starts: np.ndarray  # index of the first step of each local day (+ end)
    dst_utc: list[float]  # UTC epochs of DST changes in the period
    device_ids: list[str] = field(default_factory=list)
    qrng: np.random.Generator | None = None  # stream of the data-quality faults (_quality)

    def take_day(self, *, prefer: tuple[str, ...] = ()) -> int:
        for d in self.fault_days:
            if not prefer or self.weather.regimes[d] in prefer:
                self.fault_days.remove(d)
                return d
        if self.fault_days:
            return self.fault_days.pop(0)
        # a short sample whose free days are used up: share a day with another fault (drawn
        # from the system's own stream, so the same seed still gives the same bytes)
        return int(self.rng.integers(1, len(self.day_starts) - 2))

    def day_epoch(self, d: int) -> tuple[float, float]:
        lo, hi = int(self.day_starts[d]), int(self.day_starts[d + 1])
        return float(self.epoch[lo]), float(self.epoch[hi - 1] + STEP_S)

    def window(self, d: int, hour_lo: float, hour_hi: float, dur_s: float) -> tuple[float, float]:
        """A window of ``dur_s`` starting at a whole minute between the local hours given."""
        day0, _ = self.day_epoch(d)
        start_h = self.rng.uniform(hour_lo, hour_hi)
        t0 = day0 + 60.0 * np.floor(start_h * 60.0)
        return t0, t0 + dur_s

    def e_cum_wh(self) -> np.ndarray:
        """Cumulative generated energy before each step [Wh] (length n + 1)."""
        inc = np.clip(self.truth.p_ac_w, 0.0, None) * STEP_S / 3600.0
        return np.concatenate([[0.0], np.cumsum(inc)])

    def measured(self, decimals: int) -> np.ndarray:
        """Power as the meter reports it: 0.3 % + 0.2 W noise while the inverter runs [W]."""
        p = self.truth.p_ac_w
        on = p > INVERTER_START_W / 2
        noisy = p * (1.0 + 0.003 * self.rng.standard_normal(len(p)))
        noisy = noisy + 0.2 * self.rng.standard_normal(len(p))
        return np.round(np.where(on, np.clip(noisy, 0.0, None), p), decimals) + 0.0

    def sample_index(self, offset_steps: int = 0) -> np.ndarray:
        step = self.spec.sampling_s // STEP_S
        return np.arange(offset_steps % step, len(self.epoch), step)


def _drop(ctx: _Ctx, file: str, t: np.ndarray, keep: np.ndarray, t0: float, t1: float, why: str):
    fid = ctx.log.add(
        Fault("dropped_samples", ctx.spec.system_id, file, why, t0, t1, has_lines=False)
    )
    keep &= ~((t >= t0) & (t < t1))
    return fid


def _standard_drops(ctx: _Ctx, file: str, t: np.ndarray, keep: np.ndarray) -> None:
    """One short gap (minutes) and one long gap (hours) in daylight."""
    d = ctx.take_day()
    t0, t1 = ctx.window(d, 8.0, 15.0, 60.0 * int(ctx.rng.integers(4, 25)))
    _drop(ctx, file, t, keep, t0, t1, "no samples logged (Wi-Fi dropout of minutes)")
    d = ctx.take_day()
    t0, t1 = ctx.window(d, 9.0, 12.0, 3600.0 * float(ctx.rng.uniform(1.5, 4.0)))
    _drop(ctx, file, t, keep, t0, t1, "no samples logged (logger down for hours)")


def _outage(ctx: _Ctx, file: str, t0: float, t1: float) -> int:
    """The inverter is off for [t0, t1): the meter keeps logging exact zeros."""
    mask = (ctx.epoch >= t0) & (ctx.epoch < t1)
    ctx.truth.p_ac_w[mask] = 0.0
    return ctx.log.add(
        Fault(
            "outage_zeros",
            ctx.spec.system_id,
            file,
            "inverter off for a whole local day; the meter logs 0 W and counters stand still",
            t0,
            t1,
        )
    )


def _dst_faults(ctx: _Ctx, lf: LineFile, what: str) -> None:
    """List each DST change inside the period for a file with local wall-clock stamps."""
    for t_dst in ctx.dst_utc:
        fid = ctx.log.add(
            Fault(
                "dst_change",
                ctx.spec.system_id,
                lf.rel_path,
                f"{what} is local wall-clock time ({ctx.site.timezone}); it skips or repeats an "
                "hour here; lines = the last reading before and the first after the change",
                t_dst,
                t_dst,
            )
        )
        ts = np.array([x.t if x.kind == "good" else np.nan for x in lf.lines])
        before = np.where(ts < t_dst)[0]
        after = np.where(ts >= t_dst)[0]
        if len(before) and len(after):
            lf.tag(int(before[-1]), fid)
            lf.tag(int(after[0]), fid)


def _corrupt(ctx: _Ctx, lf: LineFile, renderer: F.Renderer, variants: list[tuple[str, dict]]):
    """Replace good lines by corrupt variants: (detail, field overrides or special key)."""
    picks = lf.candidates(ctx.rng, len(variants))
    for i, (detail, override) in zip(picks, variants):
        rec = lf.lines[i].rec
        if "__truncate__" in override:
            full = lf.lines[i].text
            text = full[: int(len(full) * override["__truncate__"])]
        elif "__garbage__" in override:
            text = F.GARBAGE[int(ctx.rng.integers(len(F.GARBAGE)))]
        else:
            text = renderer.line(rec, **override)
        fid = ctx.log.add(Fault("corrupt_line", ctx.spec.system_id, lf.rel_path, detail))
        lf.replace(i, text, fid)


def _duplicates(ctx: _Ctx, lf: LineFile, k: int) -> None:
    picks = lf.candidates(ctx.rng, k)
    fid = ctx.log.add(
        Fault(
            "duplicate_line",
            ctx.spec.system_id,
            lf.rel_path,
            "exact copy of the line before it (logger resent a message)",
        )
    )
    lf.duplicate(picks, fid)


def _lines(renderer: F.Renderer, t: np.ndarray) -> list[Line]:
    return [Line(text, tt, rec=i) for i, (text, tt) in enumerate(zip(renderer.all(), t.tolist()))]


# ---------------------------------------------------------------------------------------------
# one writer per format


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
    return [lf]


def _minute_energy(ctx: _Ctx, idx: np.ndarray, e_cum: np.ndarray, scale: float):
    """Energy of the three complete minutes before each sample, newest first [Wh * scale]."""
    per_min = 60 // STEP_S
    m = (idx // per_min) * per_min
    out = []
    for k in range(3):
        hi = np.clip(m - per_min * k, 0, None)
        lo = np.clip(m - per_min * (k + 1), 0, None)
        out.append((e_cum[hi] - e_cum[lo]) * scale)
    return m, out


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
            "total": F.integers(np.floor(e_cum[idx_k + 1] * 60.0)),
            "temp": F.fixed(ctx.truth.temp_plug_c[idx_k] + 6.0, 2),
        },
    )
    lf = LineFile(rel, sid, lines=_lines(r, t_k))
    for fid_spike, (w0, w1) in spiked:
        lf.tag_window(w0, w1, fid_spike)
    lf.tag_window(r0, r1, fid_irr)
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
    return [lf]


def _write_tasmota(ctx: _Ctx) -> list[LineFile]:
    sid = ctx.spec.system_id
    rel = f"{sid}/tasmota-mqtt.log"
    tz = ctx.site.timezone
    idx = ctx.sample_index(0)
    t = ctx.epoch[idx].astype(float)
    keep = np.ones(len(idx), dtype=bool)
    _standard_drops(ctx, rel, t, keep)
    Q.decommissioned(ctx, rel)
    p = np.round(ctx.measured(0))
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
    return [lf]


def _write_homeassistant(ctx: _Ctx) -> list[LineFile]:
    sid = ctx.spec.system_id
    rel = f"{sid}/history.csv"
    entity = "sensor.balkon_west_power"
    idx = ctx.sample_index(2)
    t = ctx.epoch[idx] + ctx.rng.uniform(0.0, 0.999, len(idx))
    p = ctx.measured(1)[idx]
    state = -p if ctx.spec.invert_power else p  # this meter counts generation as negative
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
    return [lf]


_WRITERS = {
    "mystrom-json": _write_mystrom_json,
    "mystrom-csv": _write_mystrom_csv,
    "shelly-gen1": _write_shelly_gen1,
    "shelly-gen2": _write_shelly_gen2,
    "tasmota": _write_tasmota,
    "homeassistant": _write_homeassistant,
}


# ---------------------------------------------------------------------------------------------
# the MPVBench-style wide CSV (two systems, 15-minute means, naive stamps at fixed UTC+01:00)

WIDE_OFFSET_S = 3600  # the release's stamps fit a fixed UTC+01:00


def _write_wide(ctxs: list[_Ctx], out: Path, log: FaultLog, start: str) -> dict:
    per = 900 // STEP_S
    epoch = ctxs[0].epoch
    # 15-minute bins on the UTC+01:00 clock
    first = int(np.ceil((epoch[0] + WIDE_OFFSET_S) / 900.0) * 900 - WIDE_OFFSET_S)
    i0 = int((first - epoch[0]) // STEP_S)
    n_bins = (len(epoch) - i0) // per
    sl = slice(i0, i0 + n_bins * per)
    stamps = pd.to_datetime(epoch[sl][::per] + WIDE_OFFSET_S, unit="s").strftime(
        "%Y-%m-%d %H:%M:%S"
    )
    # outage first: it changes the truth that is averaged
    outage = {}
    for ctx in ctxs:
        if ctx.spec.system_id == "3b":
            d = ctx.take_day()
            day0 = (
                pd.Timestamp(start) + pd.Timedelta(days=d) - pd.Timestamp("1970-01-01")
            ).total_seconds()
            o0, o1 = day0 - WIDE_OFFSET_S, day0 - WIDE_OFFSET_S + 86400.0
            outage[ctx.spec.system_id] = (_outage(ctx, "mpvbench/p_watt.csv", o0, o1), o0, o1)
    p_cols, t_cols = [], []
    for ctx in ctxs:
        p = ctx.measured(3)[sl].reshape(n_bins, per).mean(axis=1)
        temp = (ctx.truth.temp_plug_c + 3.0)[sl].reshape(n_bins, per).mean(axis=1)
        p_cols.append(F.fixed(p, 3))
        t_cols.append(F.fixed(temp, 2))
    header = "time," + ",".join(c.spec.system_id for c in ctxs)
    info = {}
    for name, cols in (("p_watt.csv", p_cols), ("t_celsius.csv", t_cols)):
        rows = [",".join(vals) for vals in zip(stamps, *cols)]
        rel = f"mpvbench/{name}"
        write_bytes(out / rel, ("\n".join([header, *rows]) + "\n").encode())
        info[rel] = {
            "system_id": None,
            "systems": [c.spec.system_id for c in ctxs],
            "header_lines": 1,
            "lines": len(rows),
            "good": len(rows),
            "rejected": 0,
            "duplicates": 0,
            "corrupt": 0,
            "non_reading": 0,
            "unavailable": 0,
            "skipped": 0,
            "cells": len(rows) * len(ctxs),
            "rejected_lines": [],
            "duplicate_lines": [],
            "skipped_lines": [],
            "interval_s": 900,
            "stamp_convention": "naive, fixed UTC+01:00, start of the 15-minute mean",
        }
    bin_start = epoch[sl][::per]
    for _sid, (fid, o0, o1) in outage.items():
        rows = np.where((bin_start >= o0) & (bin_start < o1))[0]
        log.faults[fid].lines.extend((rows + 2).tolist())
    return info


# ---------------------------------------------------------------------------------------------
# metadata files


def _systems_toml(ctxs: list[_Ctx]) -> dict:
    sites = {}
    for s in SITES.values():
        sites[s.site_id] = {
            "latitude_deg": s.latitude_deg,
            "longitude_deg": s.longitude_deg,
            "timezone": s.timezone,
        }
    systems = {}
    for ctx in ctxs:
        spec = ctx.spec
        entry: dict = {"site": spec.site}
        if spec.fmt != "mpvbench":
            entry["files"] = [f"{spec.system_id}/*"]
        if ctx.device_ids:
            entry["device_ids"] = list(ctx.device_ids)
        if spec.invert_power:
            entry["invert_power"] = True
        tilt = spec.tilt_deg
        if spec.system_id == CONTRADICTED_SYSTEM:
            tilt = TOML_TILT_CONTRADICTION_DEG
        entry.update(
            {
                "tilt_deg": float(tilt),
                "azimuth_deg": float(spec.azimuth_deg),
                "module_count": int(spec.module_count),
                "module_model": spec.module_model,
                "module_wp": float(spec.module_wp),
                "inverter_model": spec.inverter_model,
                "ac_power_w": float(spec.ac_power_w),
                "meter_model": spec.meter_model,
            }
        )
        systems[spec.system_id] = entry
    return {"sites": sites, "systems": systems}


_README = """# mpvbench synthetic sample (seed {seed})

This folder is **synthetic**: it was generated by `mpvbench sample OUT_DIR --seed {seed}`
(mpvbench {version}) and contains no measured data. The same seed gives the same bytes.

It imitates the raw logs of {n_systems} balcony PV systems at two sites (Pforzheim and Karlsruhe,
Europe/Berlin) from {start} for {days} days (the period contains the change to daylight-saving
time on 2024-03-31 when the default start is used). Production follows pvlib physics: Ineichen
clear sky, a seeded cloud model shared by the systems of a site, isotropic transposition, Faiman
cell temperature, a temperature coefficient, and pvwatts inverter efficiency with clipping at
the microinverter rating.

Layout:

- `systems.toml` — sites and systems (orientation in pvlib's convention, 180 = south), the file
  patterns and device ids that tie each log to its system.
- `mpvbench/` — two systems in the MPVBench release layout: wide `p_watt.csv` / `t_celsius.csv`
  (15-minute means, naive stamps at fixed UTC+01:00, interval start) and Markdown metadata.
- one folder per vendor-logged system: myStrom JSON lines (one month gzipped) and CSV, Shelly
  Gen1 `/status` and Gen2 `Switch.GetStatus` JSON lines, Tasmota MQTT `tele/.../SENSOR` lines,
  a Home Assistant `history.csv`.
- `answer_key.json` — what a correct pipeline should find. `faults` lists every injected fault
  (kind, system, file, 1-based physical line numbers of the decompressed file with the header as
  line 1, and/or a start/end in true UTC; the lines of a `clock_jump` carry stamps that are
  wrong by the stated offset). `counts` gives, per file, the data lines written and how many
  of them are good readings, lines a correct reader must reject (corrupt lines, Tasmota STATE
  messages, Home Assistant `unavailable`/`unknown` states) and exact duplicates of the line before:
  `lines = good + rejected + duplicates`, with the rejected and duplicate line numbers listed.
  `systems` gives the true parameters of each system and its true daily AC energy; `sites` gives
  the weather regime of each day.

Fault kinds: {kinds}.
"""


# ---------------------------------------------------------------------------------------------
# entry point


def _dst_changes(times: pd.DatetimeIndex, tz: str) -> list[float]:
    local = times.tz_convert(tz).tz_localize(None)
    offset = (local - times.tz_localize(None)) // pd.Timedelta("1s")
    change = np.where(np.diff(np.asarray(offset)) != 0)[0] + 1
    return [float(_epoch_s(times[[i]])[0]) for i in change]


def _clear_previous(out: Path) -> None:
    """With overwrite: remove the files a previous sample wrote (nothing else)."""
    key = out / ANSWER_KEY
    if not key.is_file():
        return
    try:
        previous = json.loads(key.read_text())
        files = list(previous.get("files", {}))
    except (ValueError, AttributeError):
        return
    for rel in files:
        path = (out / rel).resolve()
        if out.resolve() in path.parents and path.is_file():
            path.unlink()
    for folder in sorted({(out / rel).parent for rel in files}, key=lambda p: -len(p.parts)):
        if folder != out and folder.is_dir() and not any(folder.iterdir()):
            shutil.rmtree(folder)


def generate(out_dir, *, seed: int, start: str, days: int, overwrite: bool) -> SampleSummary:
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    if not isinstance(days, (int, np.integer)) or not 7 <= days <= 366:
        raise ConfigError(f"days must be an integer from 7 to 366, got {days!r}")
    try:
        start = pd.Timestamp(start).strftime("%Y-%m-%d")
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"start must be a date like 2024-03-25, got {start!r}") from exc
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise ConfigError(
                f"{out} is not empty; choose an empty folder or pass --force to write into it"
            )
        _clear_previous(out)
    out.mkdir(parents=True, exist_ok=True)

    log = FaultLog()
    ctxs: list[_Ctx] = []
    weathers: dict[str, SiteWeather] = {}
    dst = {}
    for k, site in enumerate(SITES.values()):
        times = period_times(start, days, site.timezone)
        rng = np.random.default_rng([seed, 0, k])
        force_clear = int(rng.integers(1, days - 1))
        weathers[site.site_id] = simulate_weather(site, times, start, rng, force_clear=force_clear)
        dst[site.site_id] = _dst_changes(times, site.timezone)
    for j, spec in enumerate(SYSTEMS):
        site = SITES[spec.site]
        w = weathers[spec.site]
        truth = simulate_system(spec, w, np.random.default_rng([seed, 1, j]))
        day_starts = np.searchsorted(w.day_index, np.arange(w.day_index.max() + 2))
        dst_days = {int(w.day_index[np.searchsorted(_epoch_s(w.times), t)]) for t in dst[spec.site]}
        eligible = [d for d in range(1, days - 1) if d not in dst_days]
        frng = np.random.default_rng([seed, 2, j])
        ctxs.append(
            _Ctx(
                spec, site, w, truth, _epoch_s(w.times).astype(np.int64), frng, log,
                [int(d) for d in frng.permutation(eligible)], day_starts, dst[spec.site],
            )
        )  # fmt: skip
        ctxs[-1].qrng = np.random.default_rng([seed, 3, j])

    counts: dict[str, dict] = {}
    files_of: dict[str, list[str]] = {}
    for ctx in ctxs:
        if ctx.spec.fmt == "mpvbench":
            continue
        for lf in _WRITERS[ctx.spec.fmt](ctx):
            counts[lf.rel_path] = lf.write(out, log)
            files_of.setdefault(ctx.spec.system_id, []).append(lf.rel_path)
    wide = [c for c in ctxs if c.spec.fmt == "mpvbench"]
    wide_counts = _write_wide(wide, out, log, start)
    counts.update(wide_counts)

    # metadata: Markdown (wide systems), systems.toml, with one deliberate contradiction
    pf = SITES["pforzheim"]
    end_date = (pd.Timestamp(start) + pd.Timedelta(days=days - 1)).strftime("%Y-%m-%d")
    md_files = [f"mpvbench/00_{pf.abbrev}_mpv_metadata.md"]
    write_bytes(
        out / md_files[0],
        site_markdown(pf, [c.spec for c in wide], start=start, end=end_date).encode(),
    )
    for ctx in wide:
        rel = f"mpvbench/{file_stem(ctx.spec.system_id)}_mpv_metadata.md"
        md_files.append(rel)
        write_bytes(out / rel, system_markdown(ctx.spec, pf, tilt_deg=ctx.spec.tilt_deg).encode())
        files_of.setdefault(ctx.spec.system_id, []).extend(
            ["mpvbench/p_watt.csv", "mpvbench/t_celsius.csv", rel]
        )
    log.add(
        Fault(
            "metadata_contradiction",
            CONTRADICTED_SYSTEM,
            "systems.toml",
            f"systems.toml says tilt_deg = {TOML_TILT_CONTRADICTION_DEG:.0f}, "
            f"mpvbench/{file_stem(CONTRADICTED_SYSTEM)}_mpv_metadata.md says Tilt Angle "
            f"{SYSTEMS[0].tilt_deg:.0f}°; the Markdown is right (the physics used "
            f"{SYSTEMS[0].tilt_deg:.0f}°)",
            has_lines=False,
        )
    )
    toml_doc = _systems_toml(ctxs)
    Q.metadata_faults(log, toml_doc)
    write_bytes(out / "systems.toml", tomli_w.dumps(toml_doc).encode())

    # answer key
    t_start, t_end = float(ctxs[0].epoch[0]), float(ctxs[0].epoch[-1] + STEP_S)
    systems_key = {}
    for ctx in ctxs:
        spec = ctx.spec
        e_step = np.clip(ctx.truth.p_ac_w, 0.0, None) * STEP_S / 3600.0
        daily = np.bincount(ctx.weather.day_index, weights=e_step)
        dates = pd.date_range(start, periods=len(daily), freq="D").strftime("%Y-%m-%d")
        systems_key[spec.system_id] = {
            "site": spec.site,
            "format": spec.fmt,
            "files": files_of.get(spec.system_id, []),
            "sampling_s": spec.sampling_s,
            "tilt_deg": spec.tilt_deg,
            "azimuth_deg": spec.azimuth_deg,
            "module_count": spec.module_count,
            "module_model": spec.module_model,
            "module_wp": spec.module_wp,
            "dc_power_w": spec.module_count * spec.module_wp,
            "inverter_model": spec.inverter_model,
            "ac_power_w": spec.ac_power_w,
            "meter_model": spec.meter_model,
            "invert_power": spec.invert_power,
            "device_ids": list(ctx.device_ids),
            "daily_e_wh": {d: round(float(e), 1) for d, e in zip(dates, daily)},
        }
    sites_key = {}
    for s in SITES.values():
        w = weathers[s.site_id]
        dates = pd.date_range(start, periods=len(w.regimes), freq="D").strftime("%Y-%m-%d")
        sites_key[s.site_id] = {
            "latitude_deg": s.latitude_deg,
            "longitude_deg": s.longitude_deg,
            "altitude_m": s.altitude_m,
            "timezone": s.timezone,
            "day_regimes": dict(zip(dates, w.regimes)),
            "clear_days": [d for d, r in zip(dates, w.regimes) if r == "clear"],
        }
    faults = []
    for f in log.faults:
        item = {"kind": f.kind, "system_id": f.system_id, "file": f.file}
        if f.has_lines:
            item["lines"] = sorted(f.lines)
        if f.start is not None:
            item["start"] = _iso(f.start)
            item["end"] = _iso(f.end)
        item["detail"] = f.detail
        faults.append(item)
    kinds = sorted({f["kind"] for f in faults})
    readme = _README.format(
        seed=seed, version=__version__, n_systems=len(ctxs), start=start, days=days,
        kinds=", ".join(f"`{k}`" for k in kinds),
    )  # fmt: skip
    write_bytes(out / "README.md", readme.encode())
    written = sorted([*counts, *md_files, "systems.toml", "README.md"])
    sizes = {rel: (out / rel).stat().st_size for rel in written}
    key = {
        "seed": int(seed),
        "generator": f"mpvbench {__version__}",
        "period": {
            "start": start,
            "days": days,
            "timezone": "Europe/Berlin",
            "start_utc": _iso(t_start),
            "end_utc": _iso(t_end),
            "dst_changes_utc": [_iso(t) for t in dst["pforzheim"]],
        },
        "sites": sites_key,
        "systems": systems_key,
        "faults": faults,
        "counts": counts,
        "files": sizes,
    }
    write_bytes(out / ANSWER_KEY, (json.dumps(key, indent=1) + "\n").encode())
    sizes[ANSWER_KEY] = (out / ANSWER_KEY).stat().st_size
    return SampleSummary(
        out, int(seed), pd.Timestamp(t_start, unit="s", tz="UTC"),
        pd.Timestamp(t_end, unit="s", tz="UTC"), [c.spec.system_id for c in ctxs], sizes,
        len(faults),
    )  # fmt: skip

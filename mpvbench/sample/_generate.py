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
from mpvbench.sample import _cases as K
from mpvbench.sample import _formats as F
from mpvbench.sample import _quality as Q
from mpvbench.sample._context import _Ctx, _epoch_s, _iso, _outage
from mpvbench.sample._fleet import SITES, SYSTEMS
from mpvbench.sample._lines import Fault, FaultLog, write_bytes
from mpvbench.sample._metadata import file_stem, site_markdown, system_markdown
from mpvbench.sample._physics import (
    STEP_S,
    SiteWeather,
    period_times,
    simulate_system,
    simulate_weather,
)
from mpvbench.sample._writers import WRITERS

ANSWER_KEY = "answer_key.json"
#: formats whose readings carry the meter's cumulative energy counter
COUNTER_FORMATS = ("shelly-gen1", "shelly-gen2", "tasmota")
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
    for ctx in ctxs:
        _wide_clipping(ctx, log, bin_start.astype(float), outage.get(ctx.spec.system_id))
    return info


def _wide_clipping(ctx: _Ctx, log: FaultLog, bin_start: np.ndarray, outage) -> None:
    """The clipping entry of a wide-CSV system: the rows whose whole quarter-hour the inverter
    held its rating (:func:`mpvbench.sample._cases.tag_clipping` for line logs)."""
    windows = K.clipped_windows(ctx)
    if not windows:
        return
    w = np.asarray(windows)
    k = np.searchsorted(w[:, 0], bin_start, side="right") - 1
    inside = (k >= 0) & (bin_start + 900.0 <= w[np.clip(k, 0, None), 1])
    # the quarter-hour's mean at the limit (a bridged dip inside a window lowers it)
    first = ((np.asarray(bin_start) - float(ctx.epoch[0])) // STEP_S).astype(np.int64)
    steps = first[:, None] + np.arange(900 // STEP_S)[None, :]
    mean_w = ctx.truth.p_ac_w[np.clip(steps, 0, len(ctx.epoch) - 1)].mean(axis=1)
    inside &= mean_w >= (1.0 - K.CLIPPED_BAND_SHARE) * ctx.spec.ac_power_w
    if outage is not None:
        inside &= ~((bin_start >= outage[1]) & (bin_start < outage[2]))
    fault = Fault(
        "clipping",
        ctx.spec.system_id,
        "mpvbench/p_watt.csv",
        f"the {ctx.spec.ac_power_w:.0f} W inverter holds its rating for whole quarter-hours "
        "(windows in true UTC): information, the readings are true",
        windows[0][0],
        windows[-1][1],
        lines=(np.flatnonzero(inside) + 2).tolist(),
    )
    fault.extra["windows"] = [[a, b] for a, b in windows]
    log.add(fault)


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
  Gen1 `/status` and Gen2 `Switch.GetStatus` JSON lines (`pf-plusplug`: a curl loop's bare
  responses every 30 s with no stamp added, so two polls share the device's `aenergy.minute_ts`;
  `ka-plusplug`: a collector's RPC frames with its own `ts`), Tasmota MQTT `tele/.../SENSOR`
  lines, a Home Assistant `history.csv`.
- `answer_key.json` — what a correct pipeline should find. `faults` lists every injected fault
  (kind, system, file, 1-based physical line numbers of the decompressed file with the header as
  line 1, and/or a start/end in true UTC; the lines of a `clock_jump` carry stamps that are
  wrong by the stated offset). `counts` gives, per file, the data lines written and how many
  of them are good readings, lines a correct reader must reject (corrupt lines, Tasmota STATE
  messages, Home Assistant `unavailable`/`unknown` states) and exact duplicates of the line before:
  `lines = good + rejected + duplicates`, with the rejected and duplicate line numbers listed.
  A polled file's `readings` is the number of device minutes its good lines hold: one reading
  each. `systems` gives the true parameters of each system (`meter_sign` -1: the meter counts
  generation as negative; `invert_power`: what systems.toml says) and its true daily AC energy;
  `sites` gives the weather regime of each day. Not every entry of `faults` is a fault:
  `clipping` lists the windows (true UTC) and lines in which an inverter held its rating (the
  readings are true), and every `dropped_samples` entry holds the true energy inside the gap and
  in each quarter-hour around it, and whether the meter's counter runs across it.

Fault kinds: {kinds}.
"""


# ---------------------------------------------------------------------------------------------
# entry point


def _gap_truth(ctx: _Ctx, t0: float, t1: float) -> dict:
    """True energy [Wh] inside a gap ``[t0, t1)`` and in each quarter-hour that overlaps it."""
    epoch = np.asarray(ctx.epoch, dtype=float)
    e_step = np.clip(ctx.truth.p_ac_w, 0.0, None) * STEP_S / 3600.0
    inside = (epoch >= t0) & (epoch < t1)
    q0, q1 = np.floor(t0 / 900.0) * 900.0, np.ceil(t1 / 900.0) * 900.0
    quarters = {}
    for q in np.arange(q0, q1, 900.0):
        sel = (epoch >= q) & (epoch < q + 900.0)
        quarters[_iso(q)] = round(float(e_step[sel].sum()), 2)
    return {
        "counter": ctx.spec.fmt in COUNTER_FORMATS,
        "true_e_wh": round(float(e_step[inside].sum()), 2),
        "true_quarter_hour_e_wh": quarters,
    }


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
        ctxs[-1].crng = np.random.default_rng([seed, 4, j])

    counts: dict[str, dict] = {}
    files_of: dict[str, list[str]] = {}
    for ctx in ctxs:
        if ctx.spec.fmt == "mpvbench":
            continue
        for lf in WRITERS[ctx.spec.writer or ctx.spec.fmt](ctx):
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

    # the truth inside every logger gap (the counter of a counting meter runs on across it)
    by_sid = {c.spec.system_id: c for c in ctxs}
    for f in log.faults:
        if f.kind == "dropped_samples" and f.start is not None:
            f.extra.update(_gap_truth(by_sid[f.system_id], f.start, f.end))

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
            "meter_sign": spec.meter_sign,
            "counter": spec.fmt in COUNTER_FORMATS,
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
        for name, value in f.extra.items():
            item[name] = [[_iso(a), _iso(b)] for a, b in value] if name == "windows" else value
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

"""The synthetic sample: determinism, the answer key against the files, physics against pvlib.

The line checks use small strict parsers written here, independent of the generator and of the
ingest readers: a line listed as rejected must fail them, every other line must pass.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math
import re
import time
from datetime import datetime, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd
import pvlib
import pytest
from click.testing import CliRunner

from mpvbench.cli import cli
from mpvbench.errors import ConfigError
from mpvbench.sample import generate_sample

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

BERLIN = ZoneInfo("Europe/Berlin")
SEED = 7


@pytest.fixture(scope="module")
def sample(tmp_path_factory) -> tuple[Path, dict, float]:
    out = tmp_path_factory.mktemp("sample") / "raw"
    t0 = time.perf_counter()
    generate_sample(out, seed=SEED)
    elapsed = time.perf_counter() - t0
    key = json.loads((out / "answer_key.json").read_text())
    return out, key, elapsed


def read_lines(path: Path) -> list[str]:
    raw = path.read_bytes()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    text = raw.decode("utf-8")
    assert text.endswith("\n")
    return text[:-1].split("\n")


def tree_hashes(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


# --- strict independent parsers: return (utc datetime, power W) or raise --------------------


def _number(x) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ValueError(f"not a number: {x!r}")
    return float(x)


def _iso_utc(text: str) -> datetime:
    if not text.endswith("Z"):
        raise ValueError("not UTC")
    return datetime.fromisoformat(text[:-1] + "+00:00")  # Python 3.10 does not read "Z"


def _local(text: str) -> datetime:
    naive = datetime.fromisoformat(text)
    aware = naive.replace(tzinfo=BERLIN)
    if aware.astimezone(timezone.utc).astimezone(BERLIN).replace(tzinfo=None) != naive:
        raise ValueError(f"{text} does not exist in Europe/Berlin")
    return aware.astimezone(timezone.utc)


def parse_mystrom_json(line: str):
    d = json.loads(line)
    return _iso_utc(d["ts"]), _number(d["power"])


def parse_mystrom_csv(line: str):
    ts, power, ws, relay, temp = line.split(",")
    return _iso_utc(ts), _number(float(power))


def parse_shelly_gen1(line: str):
    d = json.loads(line)
    m = d["meters"][0]
    if m["is_valid"] is not True:
        raise ValueError("invalid")
    return datetime.fromtimestamp(_number(d["unixtime"]), timezone.utc), _number(m["power"])


def parse_shelly_gen2(line: str):
    """A Switch status, bare or in an RPC frame; the collector's ``ts`` where it added one, else
    the device's ``aenergy.minute_ts`` (Shelly API docs: the first second of the last minute)."""
    d = json.loads(line)
    status = d["result"] if "result" in d else d
    stamp = d["ts"] if "ts" in d else status["aenergy"]["minute_ts"]
    return datetime.fromtimestamp(_number(stamp), timezone.utc), _number(status["apower"])


class NotAReading(Exception):
    """A well-formed line that is not a reading (skipped by the readers' documented rule)."""


def parse_tasmota(line: str):
    topic, payload = line.split(" ", 1)
    if re.fullmatch(r"tele/[^/]+/STATE", topic):
        raise NotAReading(topic)
    if not re.fullmatch(r"tele/[^/]+/SENSOR", topic):
        raise ValueError("not a SENSOR message")
    d = json.loads(payload)
    return _local(d["Time"]), _number(d["ENERGY"]["Power"])


def parse_homeassistant(line: str):
    entity, state, ts = line.split(",")
    return _iso_utc(ts), _number(float(state))


PARSERS = {
    "mystrom-json": parse_mystrom_json,
    "mystrom-csv": parse_mystrom_csv,
    "shelly-gen1": parse_shelly_gen1,
    "shelly-gen2": parse_shelly_gen2,
    "tasmota": parse_tasmota,
    "homeassistant": parse_homeassistant,
}


def parse_file(out: Path, key: dict, rel: str):
    """(line number -> (ts, p_w)) of the lines that parse, set of line numbers that fail."""
    counts = key["counts"][rel]
    fmt = key["systems"][counts["system_id"]]["format"]
    lines = read_lines(out / rel)
    first = counts["header_lines"] + 1
    ok, bad = {}, set()
    for no, line in enumerate(lines[first - 1 :], start=first):
        try:
            ok[no] = PARSERS[fmt](line)
        except NotAReading:
            assert no in counts["skipped_lines"], (rel, no)
        except (ValueError, KeyError, TypeError, IndexError, AttributeError):
            bad.add(no)
    return lines, ok, bad


def vendor_files(key: dict) -> list[str]:
    return [f for f, c in key["counts"].items() if c["system_id"] is not None]


# --- determinism ----------------------------------------------------------------------------


@pytest.mark.slow
def test_same_seed_same_bytes_different_seed_differs(tmp_path):
    # 7 days keep it quick; the period still spans the 2024-03-31 DST change
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        generate_sample(tmp_path / name, seed=seed, days=7)
    a, b, c = (tree_hashes(tmp_path / n) for n in "abc")
    assert a == b
    assert any(p.endswith(".gz") for p in a)
    assert a.keys() == c.keys()
    differing = [p for p in a if a[p] != c[p]]
    assert len(differing) >= len(a) - 3  # all data files differ; fixed metadata text may not


def test_size_and_layout(sample):
    out, key, _ = sample  # the generation time is measured in benchmarks, not asserted here
    total = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    # eleven systems for two weeks; the polled plug alone logs 40,000 responses of 300 bytes
    assert total < 60e6
    assert len(key["systems"]) >= 6
    assert {s["site"] for s in key["systems"].values()} == {"pforzheim", "karlsruhe"}
    formats = {s["format"] for s in key["systems"].values()}
    assert formats == {"mpvbench", *PARSERS}
    for rel in key["files"]:
        assert (out / rel).is_file()
    for rel in ("systems.toml", "README.md", "mpvbench/p_watt.csv", "mpvbench/t_celsius.csv"):
        assert (out / rel).is_file()
    readme = (out / "README.md").read_text()
    assert f"mpvbench sample OUT_DIR --seed {SEED}" in readme and "synthetic" in readme
    assert key["seed"] == SEED and key["generator"].startswith("mpvbench ")


def test_systems_toml_only_allowed_keys(sample):
    out, key, _ = sample
    allowed = {
        "site", "format", "files", "device_ids", "invert_power", "tilt_deg", "azimuth_deg",
        "module_count", "module_model", "module_wp", "inverter_model", "ac_power_w",
        "meter_model", "latitude_deg", "longitude_deg", "timezone", "csv",
    }  # fmt: skip
    cfg = tomllib.loads((out / "systems.toml").read_text())
    assert set(cfg) == {"sites", "systems"}
    assert set(cfg["systems"]) == set(key["systems"])
    for sid, entry in cfg["systems"].items():
        assert set(entry) <= allowed, sid
        assert entry["site"] in cfg["sites"]
        for pattern in entry.get("files", []):
            assert list(out.glob(pattern)), pattern


# --- the answer key against the files ------------------------------------------------------


def test_accounting_invariant_and_rejected_lines(sample):
    out, key, _ = sample
    for rel in vendor_files(key):
        c = key["counts"][rel]
        lines, ok, bad = parse_file(out, key, rel)
        assert len(lines) == c["lines"] + c["header_lines"], rel
        assert c["lines"] == c["good"] + c["rejected"] + c["duplicates"] + c["skipped"], rel
        assert c["rejected"] == c["corrupt"] + c["unavailable"], rel
        assert c["skipped"] == c["non_reading"], rel
        # exactly the listed lines fail a strict parser (duplicates parse: they are exact copies)
        assert bad == set(c["rejected_lines"]), rel
        assert len(c["duplicate_lines"]) == c["duplicates"]
        assert c["corrupt"] >= 1 and c["duplicates"] >= 1, rel


def test_line_faults_at_the_stated_lines(sample):
    out, key, _ = sample
    seen, cache = set(), {}
    for f in key["faults"]:
        seen.add(f["kind"])
        if f["kind"] not in ("corrupt_line", "duplicate_line", "unavailable_state"):
            continue
        c = key["counts"][f["file"]]
        if f["file"] not in cache:
            cache[f["file"]] = parse_file(out, key, f["file"])
        lines, ok, bad = cache[f["file"]]
        assert f["lines"], f
        for no in f["lines"]:
            text = lines[no - 1]
            if f["kind"] == "corrupt_line":
                assert no in bad, (f, text)
            elif f["kind"] == "duplicate_line":
                assert text == lines[no - 2] and no in c["duplicate_lines"], f
            else:
                assert text.split(",")[1] in ("unavailable", "unknown"), text
    assert seen == {
        "corrupt_line", "duplicate_line", "outage_zeros", "dropped_samples", "stuck_value",
        "clock_jump", "dst_change", "unavailable_state", "metadata_contradiction",
        # data-quality faults for mpvbench validate (mpvbench/sample/_quality.py)
        "not_commissioned", "decommissioned", "spike", "negative_power", "night_production",
        "sensor_offline", "irregular_stamps", "duplicate_stamps", "dst_gap",
        "orientation_mismatch", "rating_mismatch",
        # ordinary recordings (mpvbench/sample/_cases.py)
        "clipping", "counter_reset", "energy_mismatch", "inverted_sign",
    }  # fmt: skip


def _ts(s: str) -> datetime:
    return datetime.fromisoformat(s.replace("Z", "+00:00"))


def test_time_faults(sample):
    out, key, _ = sample
    cache = {}
    for f in key["faults"]:
        if f["file"] not in key["counts"] or key["counts"][f["file"]]["system_id"] is None:
            continue
        if f["file"] not in cache:
            cache[f["file"]] = parse_file(out, key, f["file"])
        lines, ok, _ = cache[f["file"]]
        start, end = (_ts(f["start"]), _ts(f["end"])) if "start" in f else (None, None)
        if f["kind"] == "dropped_samples":
            # start/end are true UTC; lines of a clock jump carry wrong stamps, so leave them out
            jumped = {
                n for g in key["faults"] if g["kind"] == "clock_jump" and g["file"] == f["file"]
                for n in g["lines"]
            }  # fmt: skip
            # a device stamp of the last complete minute is up to two minutes before the poll
            early = 120 if key["counts"][f["file"]].get("stamp_field") else 0
            last = end - pd.Timedelta(seconds=early)
            inside = [n for n, (t, _) in ok.items() if start <= t < last and n not in jumped]
            assert not inside, f
            assert (end - start).total_seconds() >= 60
            # the quarter-hours that overlap the gap hold it and a little more
            quarters = f["true_quarter_hour_e_wh"]
            assert min(quarters) <= f["start"] and f["true_e_wh"] <= sum(quarters.values()) + 1
        elif f["kind"] == "outage_zeros":
            powers = [ok[n][1] for n in f["lines"]]
            assert powers and all(p == 0.0 for p in powers)
            # the whole day is there: one line per sampling period
            period = key["systems"][f["system_id"]]["sampling_s"]
            assert len(powers) == pytest.approx((end - start).total_seconds() / period, abs=2)
        elif f["kind"] == "stuck_value":
            powers = {ok[n][1] for n in f["lines"]}
            assert len(powers) == 1 and powers.pop() > 1.0
            span = ok[f["lines"][-1]][0] - ok[f["lines"][0]][0]
            assert span.total_seconds() >= 2 * 3600
        elif f["kind"] == "clock_jump":
            first, last = f["lines"][0], f["lines"][-1]
            assert f["lines"] == list(range(first, last + 1))
            for n in f["lines"]:
                written = ok[n][0]
                assert start.timestamp() + 3600 <= written.timestamp() < end.timestamp() + 3600
            # the stamps jump forward by about an hour plus one period at the first line
            step = ok[first][0] - ok[first - 1][0]
            assert 3600 < step.total_seconds() < 3600 + 120


def test_dst_gap_in_local_time_files(sample):
    out, key, _ = sample
    dst = [f for f in key["faults"] if f["kind"] == "dst_change"]
    assert {key["systems"][f["system_id"]]["format"] for f in dst} == {"shelly-gen1", "tasmota"}
    for f in dst:
        lines = read_lines(out / f["file"])
        fmt = key["systems"][f["system_id"]]["format"]
        locals_ = []
        for no in range(1, len(lines) + 1):
            c = key["counts"][f["file"]]
            if no in c["rejected_lines"] or no in c["skipped_lines"]:
                continue
            d = json.loads(lines[no - 1].split(" ", 1)[1] if fmt == "tasmota" else lines[no - 1])
            if fmt == "tasmota":
                locals_.append(datetime.fromisoformat(d["Time"]))
            else:
                local = d["meters"][0]["timestamp"]
                locals_.append(datetime.fromtimestamp(local, timezone.utc).replace(tzinfo=None))
                # local epoch - UTC epoch is +1 h before the change and +2 h after
                expected = 7200 if d["unixtime"] >= _ts(f["start"]).timestamp() else 3600
                assert local - d["unixtime"] == expected
        day = [t for t in locals_ if t.date().isoformat() == "2024-03-31"]
        assert day, f
        assert not [t for t in day if t.hour == 2], "local stamps in the nonexistent hour"
        assert any(t.hour == 1 and t.minute >= 50 for t in day)
        assert any(t.hour == 3 and t.minute <= 10 for t in day)


def test_wide_csv_and_metadata(sample):
    out, key, _ = sample
    p = pd.read_csv(out / "mpvbench/p_watt.csv")
    t = pd.read_csv(out / "mpvbench/t_celsius.csv")
    assert list(p.columns) == ["time", "3a", "3b"] and list(t.columns) == list(p.columns)
    stamps = pd.to_datetime(p["time"], format="%Y-%m-%d %H:%M:%S")
    assert (stamps.diff().dropna() == pd.Timedelta("15min")).all()  # fixed offset: no DST jump
    assert stamps.iloc[0] == pd.Timestamp("2024-03-25 00:00:00")
    outage = next(
        f for f in key["faults"] if f["kind"] == "outage_zeros" and f["system_id"] == "3b"
    )
    rows = np.array(outage["lines"]) - 2
    assert len(rows) == 96 and (p["3b"].iloc[rows] == 0).all() and (p["3a"].iloc[rows] > 0).any()
    cfg = tomllib.loads((out / "systems.toml").read_text())["systems"]
    for sid in ("3a", "3b"):
        md = (out / f"mpvbench/0{sid}_mpv_metadata.md").read_text()
        assert "**Number of Solar Modules**: 2" in md
        assert "**Maximum Power (W)**: 410" in md
        orient = float(re.search(r"Azimuth angle \w+ (-?\d+)°", md).group(1))
        assert cfg[sid]["azimuth_deg"] == pytest.approx(180.0 + orient)
        tilt_md = float(re.search(r"\*\*Tilt Angle\*\*: (\d+)°", md).group(1))
        assert tilt_md == key["systems"][sid]["tilt_deg"]
        contradiction = [
            f
            for f in key["faults"]
            if f["kind"] == "metadata_contradiction" and f["system_id"] == sid
        ]
        assert (cfg[sid]["tilt_deg"] != tilt_md) == bool(contradiction)
    assert "3a" in (out / "mpvbench/00_pf_mpv_metadata.md").read_text()


# --- physics --------------------------------------------------------------------------------


def _daily_energy_wh(ok: dict, day: str, period_s: float) -> tuple[float, int]:
    """Rectangle-rule energy of one local day [Wh] and the number of samples (each sample held
    for its logger's period; a polled plug's period drifts a little above its sleep)."""
    vals = [p for t, p in ok.values() if t.astimezone(BERLIN).date().isoformat() == day]
    return sum(max(p, 0.0) for p in vals) * 86400.0 / max(len(vals), 1) / 3600.0, len(vals)


def _clear_sky_bound_wh(site: dict, sysd: dict, day: str) -> float:
    """pvlib: Ineichen clear sky -> isotropic POA -> STC rating, no losses, clipped at AC."""
    times = pd.date_range(day, periods=24 * 60, freq="1min", tz="Europe/Berlin")
    loc = pvlib.location.Location(
        site["latitude_deg"], site["longitude_deg"], altitude=site["altitude_m"]
    )
    sp = loc.get_solarposition(times)
    cs = loc.get_clearsky(times, solar_position=sp)
    poa = pvlib.irradiance.get_total_irradiance(
        sysd["tilt_deg"], sysd["azimuth_deg"], sp["apparent_zenith"], sp["azimuth"],
        cs["dni"], cs["ghi"], cs["dhi"], albedo=0.2,
    )["poa_global"].fillna(0.0)  # fmt: skip
    p = np.minimum(sysd["dc_power_w"] * poa.to_numpy() / 1000.0, sysd["ac_power_w"])
    return float(p.sum() / 60.0)


@pytest.mark.parametrize(
    "sid",
    [
        "ka-mystrom", "pf-mystrom", "ka-shelly2", "pf-shelly1", "pf-tasmota", "ka-ha",
        "ka-tasmota", "pf-plusplug", "ka-plusplug",
    ],
)  # fmt: skip
def test_clear_day_energy_within_pvlib_clear_sky_bound(sample, sid):
    out, key, _ = sample
    sysd = key["systems"][sid]
    site = key["sites"][sysd["site"]]
    faulty_days = {
        _ts(f["start"]).astimezone(BERLIN).date().isoformat()
        for f in key["faults"]
        if f["system_id"] == sid and "start" in f
    }
    days = [d for d in site["clear_days"] if d not in faulty_days]
    assert days
    day = days[0]
    sign = float(sysd["meter_sign"])  # -1: this meter counts generation negative
    ok = {}
    for rel in sysd["files"]:
        dups = set(key["counts"][rel]["duplicate_lines"])
        parsed = parse_file(out, key, rel)[1]
        ok.update({(rel, n): (t, sign * p) for n, (t, p) in parsed.items() if n not in dups})
    if sysd["format"] == "homeassistant":
        # a row only when the state changes: hold each state until the next row
        rows = sorted(ok.values())
        e_wh = sum(
            max(p, 0.0) * (t1 - t0).total_seconds() / 3600.0
            for (t0, p), (t1, _) in zip(rows, rows[1:])
            if t0.astimezone(BERLIN).date().isoformat() == day
        )
    else:
        e_wh, n = _daily_energy_wh(ok, day, sysd["sampling_s"])
        assert n == pytest.approx(86400 / sysd["sampling_s"], rel=0.01)
    bound = _clear_sky_bound_wh(site, sysd, day)
    # The bound ignores the 3 % system loss, the ~3.5 % inverter loss, the incidence-angle loss
    # and temperature derating; together they take 7-20 % in spring, so a clear day must land
    # between 75 % and 100 % of it (100 %: physically impossible to exceed on a clear day).
    assert 0.75 * bound < e_wh < 1.0 * bound, (day, e_wh, bound)
    # and the answer key's true daily energy agrees with the logged samples: the rectangle rule
    # over samples of a clear day differs from the 10 s truth by sampling noise only (< 2 %)
    assert e_wh == pytest.approx(sysd["daily_e_wh"][day], rel=0.02)
    # a cloudier day of the same site yields less than the clear day
    cloudy = [d for d, r in site["day_regimes"].items() if r == "overcast"]
    if cloudy:
        assert sysd["daily_e_wh"][cloudy[0]] < 0.8 * sysd["daily_e_wh"][day]


def test_counters_match_power_integral(sample):
    out, key, _ = sample
    checks = {
        "pf-tasmota": lambda line: (
            _local(json.loads(line.split(" ", 1)[1])["Time"]),
            1000.0 * json.loads(line.split(" ", 1)[1])["ENERGY"]["Total"],
        ),
        "ka-shelly2": lambda line: (
            datetime.fromtimestamp(json.loads(line)["ts"], timezone.utc),
            json.loads(line)["result"]["aenergy"]["total"],
        ),
        "pf-shelly1": lambda line: (
            datetime.fromtimestamp(json.loads(line)["unixtime"], timezone.utc),
            json.loads(line)["meters"][0]["total"] / 60.0,
        ),
        "ka-tasmota": lambda line: (
            _local(json.loads(line.split(" ", 1)[1])["Time"]),
            1000.0 * json.loads(line.split(" ", 1)[1])["ENERGY"]["Total"],
        ),
        # a plug that counts consumption: the feed-in is on its returned-energy counter
        "pf-plusplug": lambda line: (None, json.loads(line)["ret_aenergy"]["total"]),
        "ka-plusplug": lambda line: (None, json.loads(line)["result"]["ret_aenergy"]["total"]),
    }
    for sid, counter in checks.items():
        sysd = key["systems"][sid]
        rel = sysd["files"][0]
        lines, ok, _ = parse_file(out, key, rel)
        faulty = {
            _ts(f["start"]).astimezone(BERLIN).date()
            for f in key["faults"]
            if f["system_id"] == sid and "start" in f
        }
        by_day = {}
        dups = set(key["counts"][rel]["duplicate_lines"])
        for n in ok:
            t, p = ok[n]
            if n in dups:
                continue
            value = counter(lines[n - 1])[1]
            by_day.setdefault(t.astimezone(BERLIN).date(), []).append((t, p, value))
        checked = 0
        for day, rows in sorted(by_day.items()):
            if day in faulty or len(rows) < 0.99 * 86400 / sysd["sampling_s"] - 60:
                continue
            rows.sort()
            sign = sysd["meter_sign"]
            held_s = (rows[-1][0] - rows[0][0]).total_seconds() / (len(rows) - 1)
            integral = sum(max(sign * p, 0.0) for _, p, _ in rows[1:]) * held_s / 3600
            delta = rows[-1][2] - rows[0][2]
            # rectangle rule on samples vs the meter's own 10 s integral, plus counter rounding
            # (Tasmota 1 Wh, Shelly Gen1 1 Wmin): 3 % + 3 Wh
            assert delta == pytest.approx(integral, rel=0.03, abs=3.0), (sid, day)
            checked += 1
        assert checked >= 3, sid


def test_site_systems_correlated_and_clipped(sample):
    out, key, _ = sample
    p = pd.read_csv(out / "mpvbench/p_watt.csv")
    keep = (p["3a"] > 0) & (p["3b"] > 0)
    assert np.corrcoef(p.loc[keep, "3a"], p.loc[keep, "3b"])[0, 1] > 0.9  # one cloud field
    # the 600 W microinverter clips: 15-min means never exceed its rating (noise < 1 %)
    assert p["3a"].max() <= 600 * 1.01
    ok = parse_file(out, key, key["systems"]["ka-shelly2"]["files"][0])[1]
    powers = np.array([v[1] for v in ok.values()])
    assert powers.max() <= 800 * 1.02 and (powers > 790).sum() > 100  # 1780 Wp on 800 W
    night = [p for t, p in ok.values() if t.astimezone(BERLIN).hour in (0, 1, 2)]
    assert min(night) >= -0.5 and max(night) <= 0.0  # standby -0.5..0 W


# --- CLI ------------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_writes_and_refuses_non_empty(tmp_path):
    runner = CliRunner()
    target = tmp_path / "raw"
    res = runner.invoke(cli, ["sample", str(target), "--seed", "5", "--days", "7"])
    assert res.exit_code == 0, res.output
    assert "Wrote" in res.output and "answer_key.json" in res.output
    assert (target / "answer_key.json").is_file()
    res = runner.invoke(cli, ["sample", str(target), "--seed", "5", "--days", "7"])
    assert res.exit_code == 1
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert lines == [
        f"Error: {target} is not empty; choose an empty folder or pass --force to write into it"
    ]
    res = runner.invoke(cli, ["sample", str(target), "--seed", "6", "--days", "7", "--force"])
    assert res.exit_code == 0, res.output
    assert json.loads((target / "answer_key.json").read_text())["seed"] == 6


def test_cli_help_has_example():
    res = CliRunner().invoke(cli, ["sample", "-h"])
    assert res.exit_code == 0
    assert "mpvbench sample raw/ --seed 42" in res.output and "--force" in res.output


def test_bad_options_raise_config_error(tmp_path):
    with pytest.raises(ConfigError, match="days"):
        generate_sample(tmp_path / "x", days=3)
    with pytest.raises(ConfigError, match="start"):
        generate_sample(tmp_path / "x", start="not a date")
    with pytest.raises(ConfigError, match="seed"):
        generate_sample(tmp_path / "x", seed=-1)


# --- contract with the ingest readers -------------------------------------------------------


def test_readers_reject_exactly_the_answer_key_lines(sample):
    """Every vendor file is detected as its format, and the project's reader accepts the good
    lines and duplicates and rejects exactly the lines the answer key lists. Accepted lines of a
    polled device are readings or samples combined into one (``rows_combined``); where the key
    counts the readings (one per device minute), the reader gives as many, plus the lines that
    repeat the line before byte for byte (the key's duplicates, and night polls that repeat a
    status exactly): exact duplicates, which the pipeline then drops."""
    from mpvbench.ingest._types import ReadContext
    from mpvbench.ingest.detect import detect_format
    from mpvbench.ingest.readers import READERS

    out, key, _ = sample
    cfg = tomllib.loads((out / "systems.toml").read_text())
    for rel, c in key["counts"].items():
        sid = c["system_id"]
        fmt = detect_format(out / rel)
        assert fmt == (key["systems"][sid]["format"] if sid else "mpvbench"), rel
        if sid is None:
            continue
        tz = cfg["sites"][cfg["systems"][sid]["site"]]["timezone"]  # as the pipeline resolves it
        ctx = ReadContext(system_id=sid, tz=tz, options=cfg["systems"][sid], systems=cfg["systems"])
        read = accepted = skipped = readings = 0
        rejected: set[int] = set()
        for chunk in READERS[fmt](out / rel, ctx):
            read += chunk.rows_read
            readings += len(chunk.readings)
            accepted += len(chunk.readings) + getattr(chunk, "rows_combined", 0)
            skipped += chunk.rows_skipped
            rejected |= set(chunk.rejects["source_row"].tolist())
        assert read == c["lines"], rel
        assert skipped == c["skipped"], rel
        assert accepted == c["good"] + c["duplicates"], rel
        if "readings" in c:
            text = (out / rel).read_bytes().splitlines()
            repeats = sum(a == b for a, b in zip(text, text[1:]))  # key's and night's copies
            assert repeats >= c["duplicates"], rel
            assert readings == c["readings"] + repeats, rel
        assert rejected == set(c["rejected_lines"]), rel


# --- ordinary recordings: polled plug, clipping, inverted meters, the counter ---------------


def test_polled_plug_two_responses_share_a_device_minute(sample):
    """A curl loop every ~30 s, nothing added: the only stamp is the device's minute_ts, shared
    by the two polls of a minute. The key counts one reading per minute: the samples of a
    minute are one reading, not a conflict."""
    out, key, _ = sample
    rel = key["systems"]["pf-plusplug"]["files"][0]
    c = key["counts"][rel]
    assert c["stamp_field"] == "aenergy.minute_ts" and c["poll_s"] == 30.0
    lines, ok, _ = parse_file(out, key, rel)
    dups = set(c["duplicate_lines"])
    good = [n for n in ok if n not in dups]
    docs = [json.loads(lines[n - 1]) for n in good]
    assert all("ts" not in d and "result" not in d for d in docs)  # bare responses
    minutes = [d["aenergy"]["minute_ts"] for d in docs]
    assert len(set(minutes)) == c["readings"]
    per_minute = pd.Series(minutes).value_counts()
    assert per_minute.max() == 2 and (per_minute == 2).mean() > 0.95
    # aenergy.by_minute[0] is the energy [mWh] of the minute minute_ts starts: consecutive
    # minutes of the returned-energy counter differ by it (the counter's 1 mWh resolution)
    by_min = {d["ret_aenergy"]["minute_ts"]: d["ret_aenergy"]["by_minute"][0] for d in docs}
    first_total = {}
    for d in docs:
        first_total.setdefault(d["ret_aenergy"]["minute_ts"], d["ret_aenergy"]["total"])
    assert set(by_min) == set(first_total)
    # generation is negative power on this plug, and counts on ret_aenergy
    day = [d for d in docs if d["apower"] < -100]
    assert len(day) > 1000 and all(d["aenergy"]["by_minute"][0] == 0 for d in day)


def test_hard_limit_logged_as_one_value(sample):
    """ka-tasmota: 890 Wp on a 600 W inverter, a whole-watt meter: every reading the key lists
    as clipping is exactly the rating, and the plateaus last hours on clear days."""
    out, key, _ = sample
    f = next(f for f in key["faults"] if f["kind"] == "clipping" and f["system_id"] == "ka-tasmota")
    _, ok, _ = parse_file(out, key, f["file"])
    powers = np.array([ok[n][1] for n in f["lines"] if n in ok])
    # the truth within 1 % of the rating, the meter's 0.3 % + 0.2 W noise where below it
    assert np.all(np.abs(powers - 600.0) <= 12.0)
    assert np.mean(powers == 600.0) > 0.9  # held exactly: one value
    longest = max((_ts(b) - _ts(a)).total_seconds() for a, b in f["windows"])
    assert longest >= 3 * 3600


def test_clipping_lines_sit_at_the_rating(sample):
    """Every clipping entry: the listed readings are within the meter's noise of the rating."""
    out, key, _ = sample
    entries = [f for f in key["faults"] if f["kind"] == "clipping"]
    assert {f["system_id"] for f in entries} >= {"ka-tasmota", "ka-shelly2", "3a"}
    for f in entries:
        rating = key["systems"][f["system_id"]]["ac_power_w"]
        if f["file"].startswith("mpvbench/"):
            p = pd.read_csv(out / f["file"])[f["system_id"]].to_numpy()
            powers = p[np.array(f["lines"]) - 2]
        else:
            _, ok, _ = parse_file(out, key, f["file"])
            powers = np.array([ok[n][1] for n in f["lines"] if n in ok])
        assert len(powers) and np.all(np.abs(powers - rating) <= 0.02 * rating), f["system_id"]


def test_counter_reset_and_power_reading_low(sample):
    out, key, _ = sample
    reset = next(f for f in key["faults"] if f["kind"] == "counter_reset")
    low = next(f for f in key["faults"] if f["kind"] == "energy_mismatch")
    lines = read_lines(out / reset["file"])
    (n,) = reset["lines"]
    total = [json.loads(lines[k - 1])["meters"][0]["total"] for k in (n - 1, n)]
    assert total[1] < 0.01 * total[0]  # restarted from zero after the reboot
    t_first = json.loads(lines[n - 1])["unixtime"]
    assert _ts(reset["end"]).timestamp() <= t_first < _ts(reset["end"]).timestamp() + 60
    # the low day: the counter's rise is the truth, the power integral 85 % of it
    rows = [json.loads(lines[k - 1]) for k in low["lines"]]
    e = [r["meters"][0]["total"] / 60.0 for r in rows]
    integral = sum(max(r["meters"][0]["power"], 0.0) for r in rows[1:]) * 60 / 3600
    assert integral / (e[-1] - e[0]) == pytest.approx(0.85, abs=0.02)


def test_inverted_meters_with_and_without_the_setting(sample):
    out, key, _ = sample
    cfg = tomllib.loads((out / "systems.toml").read_text())["systems"]
    assert key["systems"]["pf-plusplug"]["meter_sign"] == -1 and cfg["pf-plusplug"]["invert_power"]
    assert key["systems"]["ka-ha"]["meter_sign"] == -1 and cfg["ka-ha"]["invert_power"]
    assert key["systems"]["ka-plusplug"]["meter_sign"] == -1
    assert "invert_power" not in cfg["ka-plusplug"]
    (f,) = [f for f in key["faults"] if f["kind"] == "inverted_sign"]
    assert f["system_id"] == "ka-plusplug"
    assert f["start"] == key["period"]["start_utc"] and f["end"] == key["period"]["end_utc"]

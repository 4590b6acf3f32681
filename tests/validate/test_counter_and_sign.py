"""The counter as a witness (``energy_mismatch``, ``counter_reset``) and meters wired the other
way (``inverted_sign``), on synthetic days with known answers.

The power is pvlib's clear-sky GHI scaled to a balcony system, every minute for four days; the
counter is its exact running integral (trapezoidal rule between the minutes, as a metering
chip integrating far faster than the log would give within 0.1 %), kept with one decimal (Wh)
or floored to whole Wh (Tasmota's 3-decimal kWh).
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pvlib
import pytest

from mpvbench.validate import checks as C
from mpvbench.validate import counter as CT
from mpvbench.validate.run import validate_system

SYSTEM = C.SystemInfo(
    "x", latitude_deg=49.0, longitude_deg=8.4, timezone="Europe/Berlin", tilt_deg=30.0,
    azimuth_deg=180.0, ac_power_w=800.0, dc_power_w=820.0,
)  # fmt: skip
START = pd.Timestamp("2024-04-08", tz="UTC")


def _days(n_days: int = 4, *, standby_w: float = -0.4) -> pd.DataFrame:
    ts = pd.date_range(START, periods=n_days * 1440, freq="60s", tz="UTC")
    ghi = pvlib.location.Location(49.0, 8.4).get_clearsky(ts, model="ineichen")["ghi"]
    p = np.clip(0.65 * ghi.to_numpy(), 0.0, 800.0)
    p = np.where(p > 2.0, p, standby_w)
    return pd.DataFrame(
        {
            "ts": ts,
            "p_w": p,
            "e_wh": 5000.0 + _integral_wh(p),
            "temp_c": 20.0,
            "interval_s": np.nan,
            "source_file": pd.Categorical(["plug.jsonl"] * len(ts)),
            "source_row": np.arange(1, len(ts) + 1),
        }
    )


def _integral_wh(p: np.ndarray) -> np.ndarray:
    """Running energy of generation [Wh] (the counter counts only one direction)."""
    gen = np.clip(p, 0.0, None)
    return np.concatenate([[0.0], np.cumsum(0.5 * (gen[1:] + gen[:-1]) * 60.0 / 3600.0)])


def _local_day(frame: pd.DataFrame, d: int) -> np.ndarray:
    """Readings of the d-th local day in Europe/Berlin (the system's zone; 22:00 UTC in April)."""
    local = frame["ts"].dt.tz_convert("Europe/Berlin").dt.tz_localize(None).dt.normalize()
    return (local == (START.tz_localize(None) + pd.Timedelta(days=d))).to_numpy()


def test_power_and_counter_agree_on_good_days():
    for counter in ("exact", "whole Wh"):
        r = _days()
        if counter == "whole Wh":
            r["e_wh"] = np.floor(r["e_wh"])
        masks, details, notes = validate_system(r, SYSTEM, C.Thresholds())
        assert not masks["energy_mismatch"].any(), counter
        assert not masks["counter_reset"].any(), counter
        e = notes["energy"]
        assert e["power_wh"] == pytest.approx(e["counter_wh"], rel=2e-3, abs=2.0)


def test_a_day_whose_power_under_reads_is_an_energy_mismatch():
    r = _days()
    bad = _local_day(r, 2)
    r.loc[bad, "p_w"] *= 0.8  # the power channel reads 20 % low; the counter stays right
    masks, details, _ = validate_system(r, SYSTEM, C.Thresholds())
    flagged = masks["energy_mismatch"]
    assert flagged[bad].all() and not flagged[~bad].any()
    (text,) = details["energy_mismatch"]
    power_wh, counter_wh = (float(x) for x in re.findall(r"(\d+) Wh", text))
    # the day's counter rise, by hand; the night standby (-0.4 W, 0.8 x) is in the power only
    day_wh = float(np.diff(_days()["e_wh"].to_numpy())[bad[1:]].sum())
    assert counter_wh == pytest.approx(day_wh, abs=1.0)
    assert power_wh / counter_wh == pytest.approx(0.8, abs=0.003)


def test_threshold_is_overridable():
    r = _days()
    r.loc[_local_day(r, 1), "p_w"] *= 0.97  # 3 % low: within the default 5 %
    assert not validate_system(r, SYSTEM, C.Thresholds())[0]["energy_mismatch"].any()
    th = C.Thresholds.from_mapping({"energy_mismatch_max_share": 0.02})
    assert validate_system(r, SYSTEM, th)[0]["energy_mismatch"].sum() == 1440


@pytest.mark.parametrize("kind", ["reset to zero", "rollover of a 5-digit counter"])
def test_a_counter_reset_is_recognised_not_read_as_negative_energy(kind):
    r = _days()
    at = int(np.flatnonzero(_local_day(r, 1))[700])  # around noon
    e = r["e_wh"].to_numpy().copy()
    if kind == "reset to zero":
        e[at:] = e[at:] - e[at] + 0.3  # the plug rebooted: its counter restarts
    else:
        e = np.mod(e + 99_999.95 - e[at - 1], 100_000.0)  # 5 digits and one decimal: wraps
    r["e_wh"] = e
    masks, details, notes = validate_system(r, SYSTEM, C.Thresholds())
    assert np.flatnonzero(masks["counter_reset"]).tolist() == [at]
    assert not masks["energy_mismatch"].any()
    (text,) = details["counter_reset"]
    assert "reset or a rollover" in text
    # the step across the reset is left out of both energies, not counted as negative
    e_tot = notes["energy"]
    assert e_tot["counter_wh"] > 0 and e_tot["power_wh"] == pytest.approx(
        e_tot["counter_wh"], rel=2e-3
    )
    steps = CT.counter_steps(r, C.Thresholds())
    assert steps.reset.sum() == 1 and not steps.compared[at - 1]


def test_a_meter_wired_the_other_way_is_inverted_sign_with_the_hint():
    r = _days()
    r["p_w"] = -r["p_w"]  # generation reported negative (on ret_aenergy)
    r["e_wh"] = 120.0  # the import counter does not move by day
    masks, details, _ = validate_system(r, SYSTEM, C.Thresholds())
    assert masks["inverted_sign"].all()
    assert "invert_power = true" in details["inverted_sign"]
    assert "[systems.x]" in details["inverted_sign"]
    # explained: no commissioning, outage, negative-power or energy finding on top
    for check in ("not_commissioned", "outage", "negative_power", "energy_mismatch"):
        assert not masks[check].any(), check


def test_the_same_meter_with_invert_power_has_no_finding():
    masks, _, _ = validate_system(_days(), SYSTEM, C.Thresholds())
    assert not masks["inverted_sign"].any() and not masks["negative_power"].any()


def test_a_load_is_not_an_inverted_meter():
    """A plug that measures a fridge (-60 W day and night) is negative power, not inverted."""
    r = _days()
    r["p_w"] = -60.0
    r["e_wh"] = np.nan
    masks, _, _ = validate_system(r, SYSTEM, C.Thresholds())
    assert not masks["inverted_sign"].any()
    assert masks["negative_power"].all()


def test_a_meter_rewired_half_way_is_inverted_from_then_on():
    r = _days()
    later = (r["ts"] >= START + pd.Timedelta(days=2)).to_numpy()
    r.loc[later, "p_w"] = -r.loc[later, "p_w"]
    r["e_wh"] = np.nan
    masks, _, _ = validate_system(r, SYSTEM, C.Thresholds())
    inv = masks["inverted_sign"]
    # days break at solar midnight, 23:26:24 UTC at 8.4 deg E: the night's last 33 minutes before
    # the rewiring belong to the first inverted day
    assert inv[later].all()
    assert inv[~later].sum() == 33 and inv[~later][-33:].all()

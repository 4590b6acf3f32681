"""Clipping is not a fault: a plateau at the inverter limit is flagged ``clipping`` (information
only) and never ``stuck``; a frozen value that no limit explains still is.

The truth here is built independently of the check's own potential chain: pvlib's Ineichen
clear sky, the isotropic plane-of-array irradiance of the array, 86 % of its STC rating
(PVWatts' default losses) and a hard limit at the rating. Four 445 Wp modules on an 800 W
inverter clip from mid-morning to mid-afternoon on a clear June day. A reading is *truly
clipped* where that truth exceeds the rating by 3 % (away from the plateau's edges, where the
check's own potential may differ from this one by a few per cent); precision and recall are
asked to reach 0.95 on those readings.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib
import pytest

from mpvbench.validate import checks as C
from mpvbench.validate.run import validate_system

RATING_W = 800.0
SYSTEM = C.SystemInfo(
    "clip", site=None, latitude_deg=49.0, longitude_deg=8.4, timezone="Europe/Berlin",
    tilt_deg=30.0, azimuth_deg=180.0, ac_power_w=RATING_W, dc_power_w=4 * 445.0,
    module_wp=445.0, module_count=4,
)  # fmt: skip
MIN_SCORE = 0.95


def _truth_w(ts: pd.DatetimeIndex, dc_w: float) -> np.ndarray:
    """Unclipped clear-sky AC power [W] from pvlib (independent of the check's chain)."""
    loc = pvlib.location.Location(SYSTEM.latitude_deg, SYSTEM.longitude_deg)
    sp = loc.get_solarposition(ts)
    cs = loc.get_clearsky(ts, model="ineichen", solar_position=sp)
    poa = pvlib.irradiance.get_total_irradiance(
        SYSTEM.tilt_deg, SYSTEM.azimuth_deg, sp["apparent_zenith"], sp["azimuth"],
        cs["dni"], cs["ghi"], cs["dhi"], model="isotropic",
    )["poa_global"].fillna(0.0)  # fmt: skip
    return np.clip(dc_w * poa.to_numpy() / 1000.0 * 0.86, 0.0, None)


def _frame(p: np.ndarray, ts: pd.DatetimeIndex) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "ts": ts,
            "p_w": p,
            "e_wh": np.nan,
            "temp_c": 25.0,
            "interval_s": np.nan,
            "source_file": pd.Categorical(["plug.jsonl"] * len(ts)),
            "source_row": np.arange(1, len(ts) + 1),
        }
    )


@pytest.fixture(scope="module")
def clear_days():
    ts = pd.date_range("2024-06-10", periods=2 * 1440, freq="60s", tz="UTC")
    unclipped = _truth_w(ts, SYSTEM.dc_power_w)
    return ts, unclipped


def _scores(mask: np.ndarray, truth: np.ndarray, dont_care: np.ndarray) -> tuple[float, float]:
    flagged = mask & ~dont_care
    tp = (flagged & truth).sum()
    return tp / max(flagged.sum(), 1), tp / max(truth.sum(), 1)


@pytest.mark.parametrize(
    "name, jitter_w, decimals",
    [
        ("exactly at the rating, 1 W resolution", 0.0, 0),
        ("exactly at the rating, 0.1 W resolution", 0.0, 1),
        ("+-2 W jitter, 1 W resolution", 2.0, 0),
        ("+-1 W jitter, 0.1 W resolution", 1.0, 1),
    ],
)
def test_plateau_at_the_rating_is_clipping_never_stuck(clear_days, name, jitter_w, decimals):
    ts, unclipped = clear_days
    rng = np.random.default_rng(1)
    p = np.minimum(unclipped, RATING_W)
    on = p >= RATING_W
    p = p + np.where(on, rng.uniform(-jitter_w, jitter_w, len(p)), 0.0)
    p = np.round(np.minimum(p, RATING_W + jitter_w), decimals)
    readings = _frame(p, ts)
    masks, details, _ = validate_system(readings, SYSTEM, C.Thresholds())
    assert not masks["stuck"].any(), name
    truly = unclipped > 1.03 * RATING_W
    edges = (unclipped > 0.97 * RATING_W) & ~truly  # the plateau's edges: not scored
    assert truly.sum() > 600  # two clear days clip for more than five hours each
    precision, recall = _scores(masks["clipping"], truly, edges)
    assert precision >= MIN_SCORE and recall >= MIN_SCORE, (name, precision, recall)
    assert "800 W" in details["clipping"] and "information only" in details["clipping"]


def test_clipping_needs_no_rating_in_the_metadata(clear_days):
    """Metadata that names the wrong inverter: the observed plateau level is found instead."""
    ts, unclipped = clear_days
    p = np.round(np.minimum(unclipped, RATING_W))
    wrong = C.SystemInfo(**{**SYSTEM.__dict__, "ac_power_w": 600.0})
    masks, details, _ = validate_system(_frame(p, ts), wrong, C.Thresholds())
    assert not masks["stuck"].any()
    truly = unclipped > 1.03 * RATING_W
    precision, recall = _scores(masks["clipping"], truly, (unclipped > 0.97 * RATING_W) & ~truly)
    assert precision >= MIN_SCORE and recall >= MIN_SCORE
    assert "800 W" in details["clipping"]


def test_a_smooth_peak_below_the_rating_is_no_plateau(clear_days):
    """One 445 Wp module on the 800 W inverter: its noon peak stays within 1 % of the observed
    maximum for half an hour, but the potential hardly changes there: no clipping."""
    ts, _ = clear_days
    single = C.SystemInfo(**{**SYSTEM.__dict__, "dc_power_w": 445.0, "module_count": 1})
    p = np.round(_truth_w(ts, 445.0), 1)
    masks, _, _ = validate_system(_frame(p, ts), single, C.Thresholds())
    assert p.max() < 0.6 * RATING_W
    assert not masks["clipping"].any() and not masks["stuck"].any()


def _frozen(p, ts, start, end, value):
    p = p.copy()
    sel = (ts >= start) & (ts < end)
    p[sel] = value
    return p, np.asarray(sel)


def test_frozen_values_no_limit_explains_are_still_stuck(clear_days):
    ts, unclipped = clear_days
    p = np.round(np.minimum(unclipped, RATING_W))
    day = pd.Timestamp("2024-06-10", tz="UTC")
    # below the rating, in the morning
    below, sel_below = _frozen(p, ts, day + pd.Timedelta("5h"), day + pd.Timedelta("7h"), 420.0)
    # at the rating, at night
    night, sel_night = _frozen(
        p, ts, day + pd.Timedelta("21h"), day + pd.Timedelta("22h30min"), RATING_W
    )
    # at the rating, but in hours whose clear-sky potential is far below it (early morning)
    low = (ts < day + pd.Timedelta("12h")) & (unclipped > 50) & (unclipped < 0.6 * RATING_W)
    first, last = ts[low][0], ts[low][-1]
    dawn, sel_dawn = _frozen(p, ts, first, last, RATING_W)
    for name, values, sel in (
        ("below the rating", below, sel_below),
        ("at night", night, sel_night),
        ("not matching clear sky", dawn, sel_dawn),
    ):
        masks, _, _ = validate_system(_frame(values, ts), SYSTEM, C.Thresholds())
        assert masks["stuck"][sel].mean() > 0.95, name
        assert not (masks["clipping"] & masks["stuck"]).any(), name
        assert not masks["stuck"][~sel].any(), name


def test_a_frozen_plateau_that_outlasts_the_sun_is_stuck_as_a_whole(clear_days):
    """Frozen at the rating from noon until after sunset: one frozen value; the hours a limit
    could explain are not spared, and none of the run is called clipping."""
    ts, unclipped = clear_days
    p = np.round(np.minimum(unclipped, RATING_W))
    day = pd.Timestamp("2024-06-10", tz="UTC")
    values, sel = _frozen(p, ts, day + pd.Timedelta("11h"), day + pd.Timedelta("20h"), RATING_W)
    masks, _, _ = validate_system(_frame(values, ts), SYSTEM, C.Thresholds())
    assert masks["stuck"][sel].all()
    assert not masks["clipping"][sel].any()
    # the other day's plateau is still clipping
    assert masks["clipping"][np.asarray(ts >= day + pd.Timedelta("1D"))].sum() > 300


def test_a_same_site_system_that_does_not_produce_denies_the_limit(clear_days):
    """Frozen at the rating while the site's other plug (same clouds) produces nothing: an
    overcast hour at a clear-sky time, so no limit can explain the value: stuck."""
    ts, unclipped = clear_days
    p = np.round(np.minimum(unclipped, RATING_W))
    day = pd.Timestamp("2024-06-10", tz="UTC")
    values, sel = _frozen(p, ts, day + pd.Timedelta("10h"), day + pd.Timedelta("12h"), RATING_W)
    buckets = pd.date_range(ts[0], ts[-1], freq="300s")
    dark = (buckets >= day + pd.Timedelta("9h")) & (buckets < day + pd.Timedelta("13h"))
    site = pd.DataFrame(
        {"system_id": "other", "bucket": buckets, "p_w": np.where(dark, 0.0, 300.0), "temp_c": 20.0}
    )
    sited = C.SystemInfo(**{**SYSTEM.__dict__, "site": "s"})
    masks, _, _ = validate_system(
        _frame(values, ts), sited, C.Thresholds(), site=site, ratings={"other": 600.0}
    )
    assert masks["stuck"][sel].all()
    assert not masks["clipping"][sel].any()

"""MPV per-Wp profiles from a store's profiles and the mapping onto steps."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mpvbench.simulate.mpv_profiles import (
    fill_missing,
    simbench_per_wp_profiles,
    store_per_wp_profiles,
    w_to_mw,
)

STEPS = pd.date_range("2016-06-01 10:00", periods=4, freq="15min", tz="UTC")


class ProfilesStore:
    """A store with systems() and profiles() only."""

    def __init__(self, systems, profiles):
        self._systems, self._profiles = systems, profiles

    def systems(self):
        return self._systems

    def profiles(self, system_ids=None, start=None, end=None, wide=False):
        return self._profiles


class ReadingsStore(ProfilesStore):
    """Readings but no profiles built: the simulation does not resample readings itself."""

    def __init__(self, systems, readings):
        super().__init__(systems, pd.DataFrame(columns=["system_id", "ts", "p_w", "source"]))
        self._readings = readings

    def readings(self, system_ids=None, start=None, end=None, columns=None):
        return self._readings


def test_w_to_mw():
    assert w_to_mw(800.0) == pytest.approx(8e-4)
    np.testing.assert_allclose(w_to_mw(np.array([1e6, 5e5])), [1.0, 0.5])


def test_store_profiles_mapped_by_month_day_time_and_normalised_by_wp():
    systems = pd.DataFrame({"system_id": ["a", "b", "c"], "dc_power_w": [800.0, 1000.0, np.nan]})
    rows = []
    for sid in ("a", "b", "c"):
        for year, base in ((2023, 400.0), (2024, 999.0)):
            for k in range(3):  # 10:00, 10:15, 10:30 on 1 June (10:45 missing)
                rows.append(
                    (
                        sid,
                        pd.Timestamp(f"{year}-06-01 10:00", tz="UTC") + k * pd.Timedelta("15min"),
                        base + k,
                        900.0,
                    )
                )
    prof = pd.DataFrame(rows, columns=["system_id", "ts", "p_w", "interval_s"])
    prof["source"] = "measured"
    pool = store_per_wp_profiles(ProfilesStore(systems, prof), STEPS)
    assert pool.columns.tolist() == ["a", "b"]  # c has no dc_power_w
    # earliest year wins: 2023 values 400, 401, 402 W; 10:45 missing -> NaN
    np.testing.assert_allclose(pool["a"].to_numpy()[:3], np.array([400.0, 401.0, 402.0]) / 800.0)
    np.testing.assert_allclose(pool["b"].to_numpy()[:3], np.array([400.0, 401.0, 402.0]) / 1000.0)
    assert np.isnan(pool["a"].iloc[3])
    filled, n = fill_missing(pool["a"].to_numpy(), np.full(4, 0.123))
    assert n == 1 and filled[3] == 0.123 and filled[0] == pool["a"].iloc[0]


def test_store_profiles_skip_missing_rows():
    systems = pd.DataFrame({"system_id": ["a"], "dc_power_w": [500.0]})
    prof = pd.DataFrame(
        {
            "system_id": "a",
            "ts": STEPS.map(lambda t: t.replace(year=2024)),
            "p_w": [100.0, 200.0, 300.0, 0.0],
            "source": ["measured", "interpolated", "modelled", "missing"],
        }
    )
    pool = store_per_wp_profiles(ProfilesStore(systems, prof), STEPS)
    np.testing.assert_allclose(pool["a"].to_numpy()[:3], [0.2, 0.4, 0.6])
    assert np.isnan(pool["a"].iloc[3])
    sources = pool.attrs["sources"]["a"].tolist()
    assert sources == ["measured", "interpolated", "modelled", ""]


def test_store_without_usable_data_gives_an_empty_pool():
    systems = pd.DataFrame({"system_id": ["a"], "dc_power_w": [500.0]})
    prof = pd.DataFrame(
        {
            "system_id": ["a"],
            "ts": pd.to_datetime(["2023-01-05 10:00"], utc=True),
            "p_w": [50.0],
            "source": "measured",
        }
    )
    assert store_per_wp_profiles(ProfilesStore(systems, prof), STEPS).shape[1] == 0
    # readings without built profiles: nothing usable (no resampling inside the simulation)
    readings = pd.DataFrame(
        {"system_id": "a", "ts": STEPS.map(lambda t: t.replace(year=2023)), "p_w": 50.0}
    )
    assert store_per_wp_profiles(ReadingsStore(systems, readings), STEPS).shape[1] == 0


def test_simbench_fallback_profiles():
    from mpvbench.simulate.grids import load_grid

    net = load_grid("1-LV-rural1--2-sw")
    pool = simbench_per_wp_profiles(net, start_step=100, n_steps=5)
    assert pool.columns.tolist() == ["PV5", "PV6", "PV8"]
    np.testing.assert_array_equal(
        pool["PV8"].to_numpy(), net.profiles["renewables"]["PV8"].iloc[100:105].to_numpy()
    )


def test_real_release_profiles(mpvbench_release):
    """System 1a of the MPVBench release (2 x 410 Wp, its metadata) through its profiles.

    The release's wide CSV is read in place; its stamps are taken as UTC here only to exercise the
    mapping (the ingest decides their time zone). Its profiles come from
    :func:`mpvbench.profiles.profiles_from_frames` (no flags, no fill).
    """
    from mpvbench.profiles import profiles_from_frames

    wide = pd.read_csv(mpvbench_release / "p_watt.csv", usecols=["time", "1a"])
    readings = pd.DataFrame(
        {
            "system_id": "1a",
            "ts": pd.to_datetime(wide["time"]).dt.tz_localize("UTC"),
            "p_w": wide["1a"].astype(float),
            "interval_s": 900.0,
        }
    )
    systems = pd.DataFrame({"system_id": ["1a"], "dc_power_w": [820.0]})
    prof = profiles_from_frames(readings, systems, fill="none")
    steps = pd.date_range("2016-06-01", periods=30 * 96, freq="15min", tz="UTC")
    pool = store_per_wp_profiles(ProfilesStore(systems, prof), steps)
    per_wp = pool["1a"].to_numpy()
    covered = np.isfinite(per_wp)
    assert covered.mean() > 0.9  # June 2024 is in the release
    # physical: a 600 VA microinverter on 820 Wp cannot exceed 600 / 820 W/Wp (+ meter error)
    assert np.nanmax(per_wp) <= 600.0 / 820.0 * 1.05
    # daytime production: the June mean per Wp is a few percent of peak at least
    assert np.nanmean(per_wp) > 0.02
    assert set(pool.attrs["sources"]["1a"]) <= {"measured", ""}

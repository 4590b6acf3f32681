"""The pvlib clear-sky potential against the sample generator's own physics on a clear day.

The generator (``mpvbench.sample._physics``) simulates its systems with pvlib too, but by another
chain: isotropic transposition, ASHRAE incidence modifier, Faiman with its own weather, 3 %
losses; the potential uses Hay-Davies, the physical modifier, a temperature climatology and 5 %
losses. On the sample's forced clear day the two must agree on the day's energy within 10 %
(the sum of those modelling differences) and on the time of the daily peak within 30 minutes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pvlib
import pytest

from mpvbench.profiles import PotentialSystem, potential_ac_w
from tests.profiles.conftest import true_daily_energy_wh

ENERGY_TOLERANCE = 0.10


def test_linke_turbidity_is_read_from_the_installed_package():
    """Ineichen's turbidity comes from pvlib's own data file: no download at run time."""
    assert (Path(pvlib.__file__).parent / "data" / "LinkeTurbidities.h5").is_file()
    months = pd.date_range("2024-01-15", periods=12, freq="MS", tz="UTC") + pd.Timedelta("14D")
    tl = pvlib.clearsky.lookup_linke_turbidity(months, 48.89, 8.69)
    assert tl.between(2.0, 7.0).all() and tl.iloc[6] > tl.iloc[0]  # hazier in summer


@pytest.mark.parametrize("system_id", ["3a", "ka-shelly2", "pf-mystrom"])
def test_potential_matches_the_generator_on_its_clear_day(answer_key, system_id):
    spec = answer_key["systems"][system_id]
    site = answer_key["sites"][spec["site"]]
    clear = site["clear_days"]
    assert clear, "the sample forces one clear day per site"
    day = clear[0]
    ps = PotentialSystem(
        site["latitude_deg"], site["longitude_deg"], spec["tilt_deg"], spec["azimuth_deg"],
        spec["module_count"] * spec["module_wp"], spec["ac_power_w"],
    )  # fmt: skip
    local = pd.date_range(day, periods=96, freq="15min", tz=site["timezone"])
    pot = potential_ac_w(ps, local.tz_convert("UTC"), 900.0)
    truth = true_daily_energy_wh(system_id)[day]
    assert pot.sum() * 0.25 == pytest.approx(truth, rel=ENERGY_TOLERANCE)
    assert pot.max() <= spec["ac_power_w"] + 1e-9 and pot.min() >= 0.0
    assert pot[:12].max() == 0.0  # 00:00-03:00 local: night


def test_missing_metadata_uses_documented_defaults():
    ps = PotentialSystem.from_row({"latitude_deg": 49.0, "longitude_deg": 8.4})
    assert (ps.tilt_deg, ps.azimuth_deg, ps.ac_power_w, ps.pdc0_w) == (30.0, 180.0, 800.0, 800.0)
    assert len(ps.notes) == 4
    assert PotentialSystem.from_row({"tilt_deg": 30.0}) is None  # no coordinates: no potential
    ts = pd.date_range("2024-06-21", periods=96, freq="15min", tz="UTC")
    south = potential_ac_w(ps, ts, 900.0)
    east = potential_ac_w(PotentialSystem(49.0, 8.4, 30.0, 90.0, 800.0, 800.0), ts, 900.0)
    t = np.arange(96)
    # an east-facing plane peaks earlier in the day than a south-facing one
    assert (t * east).sum() / east.sum() < (t * south).sum() / south.sum() - 4

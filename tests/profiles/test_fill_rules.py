"""The filling rules on synthetic intervals with known answers.

A system that always produces exactly ``K_TRUE`` times its clear-sky potential has a constant
clear-sky index, so every rule must give back ``K_TRUE x potential`` in its gaps: interpolation
(constant index), the own-index fill (ratio of a constant), the same-site fill (the calibration
recovers the factor between two systems). Tolerance 1e-9 relative: only float rounding.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mpvbench.profiles import MAX_SELF_FILL_S, PotentialSystem, Sibling, fill_gaps, potential_ac_w

K_TRUE = 0.6
RES = 900.0
STARTS = pd.date_range("2024-05-01", "2024-06-15", freq="15min", tz="UTC", inclusive="left")
SYSTEM = PotentialSystem(48.89, 8.69, 30.0, 180.0, 820.0, 800.0)
POT = potential_ac_w(SYSTEM, STARTS, RES)
PER_DAY = 96


def _measured(k: float = K_TRUE) -> tuple[np.ndarray, np.ndarray]:
    return k * POT * RES / 3600.0, np.full(len(POT), RES)


def _hide(e, c, a, b):
    e, c = e.copy(), c.copy()
    e[a:b], c[a:b] = 0.0, 0.0
    return e, c


def _fill(e, c, **kw):
    return fill_gaps(e, c, POT, resolution_s=RES, starts=STARTS, ac_power_w=800.0, **kw)


def test_short_gap_is_interpolated():
    a = 20 * PER_DAY + 40  # 10:00 UTC, four intervals: one hour
    e, c = _hide(*_measured(), a, a + 4)
    res = _fill(e, c)
    assert list(res.source[a : a + 4]) == ["interpolated"] * 4
    np.testing.assert_allclose(res.p_w[a : a + 4], K_TRUE * POT[a : a + 4], rtol=1e-9)
    assert (res.source[:a] == "measured").all()


def test_gap_of_three_days_without_siblings_uses_the_own_index():
    a = 20 * PER_DAY
    b = a + int(MAX_SELF_FILL_S // RES)
    e, c = _hide(*_measured(), a, b)
    res = _fill(e, c)
    day = POT[a:b] > 0
    assert (res.source[a:b][day] == "modelled").all()
    np.testing.assert_allclose(res.p_w[a:b], K_TRUE * POT[a:b], rtol=1e-9, atol=1e-12)


def test_longer_gap_without_siblings_stays_missing_except_nights():
    a = 20 * PER_DAY
    b = a + int(MAX_SELF_FILL_S // RES) + 2 * PER_DAY  # five days
    e, c = _hide(*_measured(), a, b)
    res = _fill(e, c)
    day = POT[a:b] > 0
    assert (res.source[a:b][day] == "missing").all() and np.isnan(res.p_w[a:b][day]).all()
    assert (res.source[a:b][~day] == "modelled").all() and (res.p_w[a:b][~day] == 0.0).all()


@pytest.mark.parametrize("weeks", [1, 3, 6])
def test_weeks_are_filled_from_a_same_site_system(weeks):
    # six weeks: no own measurement within CALIBRATION_DAYS of the middle: the wide window
    a = 15 * PER_DAY if weeks < 6 else 2 * PER_DAY
    b = a + weeks * 7 * PER_DAY
    e, c = _hide(*_measured(), a, b)
    other = PotentialSystem(48.89, 8.69, 45.0, 135.0, 800.0, 600.0)
    pot_other = potential_ac_w(other, STARTS, RES)
    sib = Sibling("other", 0.3 * pot_other, pot_other, 600.0)  # half our index, another plane
    res = _fill(e, c, siblings=[sib])
    assert (res.source[a:b] == "modelled").all()
    assert (res.sibling[a:b][POT[a:b] > 0] == "other").all()
    np.testing.assert_allclose(res.p_w[a:b], K_TRUE * POT[a:b], rtol=1e-9, atol=1e-9)


def test_not_commissioned_is_never_filled_and_partial_intervals_keep_their_energy():
    e, c = _measured()
    excluded = np.zeros(len(POT), bool)
    excluded[: 3 * PER_DAY] = True
    c[5 * PER_DAY + 48] = RES / 3  # a third of 12:00-12:15 measured
    e[5 * PER_DAY + 48] /= 3
    res = _fill(e, c, excluded=excluded)
    assert (res.source[: 3 * PER_DAY] == "missing").all()
    k = 5 * PER_DAY + 48
    assert res.source[k] == "interpolated"
    assert res.e_wh[k] == pytest.approx(K_TRUE * POT[k] * 0.25, rel=1e-9)


def test_fill_none_marks_every_gap_missing():
    a = 20 * PER_DAY + 40
    e, c = _hide(*_measured(), a, a + 4)
    res = _fill(e, c, fill=False)
    assert (res.source[a : a + 4] == "missing").all()
    assert (res.source[:a] == "measured").all()


def _daily_weather(seed: int) -> np.ndarray:
    """A clear-sky index per day, 0.2-0.9, the same all day [-]."""
    k_day = np.random.default_rng(seed).uniform(0.2, 0.9, len(STARTS) // PER_DAY)
    return np.repeat(k_day, PER_DAY)


def _neighbour(k: np.ndarray) -> Sibling:
    """A system at another site (other plane and rating) with index ``0.5 k``."""
    other = PotentialSystem(49.01, 8.40, 45.0, 135.0, 800.0, 600.0)
    pot_other = potential_ac_w(other, STARTS, RES)
    return Sibling("elsewhere", 0.5 * k * pot_other, pot_other, 600.0)


def test_a_neighbour_under_the_same_weather_fills_a_gap_of_two_days():
    # both systems see the same day-to-day weather: the neighbour's index, calibrated (factor
    # 2), gives the truth back exactly where it is stable; the own measurements around the gap
    # cannot know the hidden days' weather
    k = _daily_weather(1)
    truth = k * POT
    a, b = 20 * PER_DAY, 22 * PER_DAY
    e, c = _hide(truth * RES / 3600.0, np.full(len(POT), RES), a, b)
    res = _fill(e, c, neighbours=[_neighbour(k)])
    own = _fill(e, c)
    used = res.sibling[a:b] == "elsewhere"
    stable = POT[a:b] >= 0.03 * 800.0
    assert used[stable].all()
    np.testing.assert_allclose(res.p_w[a:b][used], truth[a:b][used], rtol=1e-9)
    # twilight (the neighbour's index unstable) comes from the own index: a few Wh per day
    e_true = truth[a:b].sum() * RES / 3600.0
    assert abs(res.e_wh[a:b].sum() - e_true) < 0.01 * e_true
    assert abs(own.e_wh[a:b].sum() - e_true) > 0.05 * e_true  # the test can tell them apart


def test_a_neighbour_is_not_used_where_the_own_measurements_predict_better():
    # this system's index is constant (its own measurements predict every day exactly); the
    # neighbour's weather varies: it must not replace the own-index fill
    a, b = 20 * PER_DAY, 22 * PER_DAY
    e, c = _hide(*_measured(), a, b)
    res = _fill(e, c, neighbours=[_neighbour(_daily_weather(2))])
    assert (res.sibling == "").all()
    np.testing.assert_allclose(res.p_w[a:b], K_TRUE * POT[a:b], rtol=1e-9, atol=1e-12)


def test_a_neighbour_does_not_lengthen_the_longest_fill():
    k = _daily_weather(3)
    a = 20 * PER_DAY
    b = a + int(MAX_SELF_FILL_S // RES) + 2 * PER_DAY  # five days
    e, c = _hide(k * POT * RES / 3600.0, np.full(len(POT), RES), a, b)
    res = _fill(e, c, neighbours=[_neighbour(k)])
    day = POT[a:b] > 0
    assert (res.source[a:b][day] == "missing").all()


def test_distance_between_karlsruhe_and_pforzheim():
    from mpvbench.profiles._build import _distance_km, _Prepared

    def at(lat, lon):
        return _Prepared(None, None, 600.0, None, [], lat, lon)

    # reference: spherical law of cosines on the same sphere (R = 6371 km)
    lat1, lon1, lat2, lon2 = np.radians([48.89, 8.70, 49.01, 8.40])
    ref = 6371.0 * np.arccos(
        np.sin(lat1) * np.sin(lat2) + np.cos(lat1) * np.cos(lat2) * np.cos(lon2 - lon1)
    )
    assert _distance_km(at(48.89, 8.70), at(49.01, 8.40)) == pytest.approx(ref, rel=1e-9)
    assert 20.0 < ref < 30.0
    assert _distance_km(at(48.89, 8.70), at(None, None)) == float("inf")

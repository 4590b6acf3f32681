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

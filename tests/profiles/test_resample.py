"""Resampling: hand-calculated energies, and the energy-conservation property.

Tolerances: every energy here is a sum of at most a few thousand float64 products of values
below 1e4, so 1e-9 Wh (relative 1e-12) is far above the rounding error and far below any
modelling mistake (a misplaced span moves whole watt-seconds, about 3e-4 Wh).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpvbench.profiles import max_span_s, profiles_from_frames, resample_spans

NS = 1_000_000_000
T0 = pd.Timestamp("2024-06-01 10:00", tz="UTC").value


def _bounds(n: int, res_s: int = 900) -> np.ndarray:
    return T0 + np.arange(n + 1, dtype=np.int64) * res_s * NS


def test_aggregated_means_are_interval_means():
    ts = _bounds(3)[:3]
    e, c = resample_spans(
        ts, np.array([100.0, 200.0, 300.0]), bounds_ns=_bounds(3),
        interval_s=np.full(3, 900.0), span_max_s=900,
    )  # fmt: skip
    np.testing.assert_allclose(e, [25.0, 50.0, 75.0], atol=1e-9)
    np.testing.assert_allclose(c, 900.0)


def test_trapezoid_between_samples_and_boundary_split():
    # samples at 10:00, 10:10, 10:20 (600 s apart), resolution 15 min, gap threshold 900 s
    ts = T0 + np.array([0, 600, 1200]) * NS
    p = np.array([0.0, 60.0, 120.0])
    e, c = resample_spans(ts, p, bounds_ns=_bounds(2), span_max_s=900)
    # span 1: 0..600 s, 30 W mean -> 5 Wh; span 2: 600..1200 s, 90 W mean -> 15 Wh,
    # of which 300/600 fall in the first interval
    np.testing.assert_allclose(e, [5.0 + 7.5, 7.5], atol=1e-9)
    np.testing.assert_allclose(c, [900.0, 300.0], atol=1e-9)


def test_samples_further_apart_than_the_threshold_are_a_gap():
    ts = T0 + np.array([0, 60, 600, 660]) * NS
    e, c = resample_spans(ts, np.full(4, 36.0), bounds_ns=_bounds(1), span_max_s=120)
    np.testing.assert_allclose(c, [120.0])
    np.testing.assert_allclose(e, [36.0 * 120 / 3600])


def test_counter_increments_win_over_power_and_resets_fall_back():
    ts = T0 + np.array([0, 300, 600, 900]) * NS
    p = np.array([100.0, 100.0, 100.0, 100.0])
    e_counter = np.array([1000.0, 1010.0, 5.0, 15.0])  # +10 Wh, reset, +10 Wh
    e, c = resample_spans(ts, p, bounds_ns=_bounds(1), e_wh=e_counter, span_max_s=900)
    # 10 Wh (counter) + 100 W x 300 s (trapezoid across the reset) + 10 Wh
    np.testing.assert_allclose(e, [10.0 + 100.0 * 300 / 3600 + 10.0])
    np.testing.assert_allclose(c, [900.0])


def test_invalid_readings_leave_their_spans_uncovered():
    ts = T0 + np.arange(0, 900, 100) * NS
    valid = np.ones(9, bool)
    valid[4] = False  # drops the spans 300-400 and 400-500
    e, c = resample_spans(ts, np.full(9, 72.0), bounds_ns=_bounds(1), valid=valid, span_max_s=900)
    np.testing.assert_allclose(c, [800.0 - 200.0])
    np.testing.assert_allclose(e, [72.0 * 600 / 3600])


def test_max_span_from_median_spacing():
    ts = T0 + np.arange(0, 1000, 10) * NS
    assert max_span_s(ts, 900) == 60.0  # 3 x 10 s is below the 60 s floor
    ts = T0 + np.arange(0, 10000, 60) * NS
    assert max_span_s(ts, 900) == 180.0
    assert max_span_s(ts, 120) == 120.0  # never above the resolution


# -- the property -------------------------------------------------------------------------------


def _reference_energy(readings: pd.DataFrame, res_s: int) -> dict[pd.Timestamp, tuple]:
    """Time-weighted energy [Wh] and covered time [s] per interval, span by span, in Python.

    The definition of the module docstring written out with loops and exact overlaps, as the
    independent reference of the property test.
    """
    r = readings.sort_values("ts").reset_index(drop=True)
    t = [(x.value - T0) / NS for x in r["ts"]]
    p, e, iv = list(r["p_w"]), list(r["e_wh"]), list(r["interval_s"])
    inst = [i for i in range(len(t)) if not (iv[i] == iv[i] and iv[i] > 0)]
    gaps = np.diff([t[i] for i in inst])
    span_max = min(max(3.0 * float(np.median(gaps)), 60.0), res_s) if len(gaps) else res_s
    spans = []
    for i in range(len(t)):
        nxt = t[i + 1] if i + 1 < len(t) else float("inf")
        if iv[i] == iv[i] and iv[i] > 0:
            end = min(t[i] + iv[i], nxt)
            if end > t[i]:
                spans.append((t[i], end, p[i] * (end - t[i]) / 3600))
        elif i + 1 < len(t) and nxt - t[i] <= span_max:
            dt = nxt - t[i]
            de = e[i + 1] - e[i] if e[i] == e[i] and e[i + 1] == e[i + 1] else float("nan")
            if de == de and 0 <= de <= 5000.0 * dt / 3600:
                energy = de
            elif iv[i + 1] == iv[i + 1] and iv[i + 1] > 0:
                energy = p[i] * dt / 3600
            else:
                energy = (p[i] + p[i + 1]) / 2 * dt / 3600
            spans.append((t[i], nxt, energy))
    out = {}
    first = int(np.floor(t[0] / res_s))
    last = int(np.ceil(max(s[1] for s in spans) / res_s)) if spans else first + 1
    for k in range(first, last):
        a, b = k * res_s, (k + 1) * res_s
        energy = covered = 0.0
        for s0, s1, en in spans:
            overlap = max(0.0, min(b, s1) - max(a, s0))
            if overlap > 0:
                energy += en * overlap / (s1 - s0)
                covered += overlap
        out[pd.Timestamp(T0 + a * NS, tz="UTC")] = (energy, covered)
    return out


@st.composite
def _readings(draw):
    n = draw(st.integers(2, 120))
    steps = draw(st.lists(st.integers(1, 400), min_size=n - 1, max_size=n - 1))
    offset = draw(st.integers(0, 899))
    t = offset + np.concatenate([[0], np.cumsum(steps)])
    p = draw(st.lists(st.floats(-5.0, 900.0, allow_nan=False), min_size=n, max_size=n))
    kind = draw(st.sampled_from(["instant", "aggregated", "counter", "mixed"]))
    iv = np.full(n, np.nan)
    e = np.full(n, np.nan)
    if kind == "aggregated":
        iv[:] = draw(st.sampled_from([60.0, 300.0, 900.0]))
    elif kind == "mixed":
        iv[: n // 2] = 300.0
    if kind == "counter":
        inc = draw(st.lists(st.floats(0.0, 40.0), min_size=n, max_size=n))
        e = 1000.0 + np.cumsum(inc)
        if draw(st.booleans()):
            e[n // 2 :] -= 900.0  # a counter reset
    return pd.DataFrame(
        {
            "system_id": "x",
            "ts": pd.to_datetime(T0 + t * NS, utc=True),
            "p_w": p,
            "e_wh": e,
            "interval_s": iv,
        }
    )


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(readings=_readings())
def test_measured_energy_equals_time_weighted_energy_of_the_readings(readings):
    """Where ``source == "measured"``, ``e_wh`` is the readings' time-weighted energy; the
    readings passed in are left exactly as they were."""
    before = readings.copy(deep=True)
    systems = pd.DataFrame({"system_id": ["x"]})  # no metadata: nothing is modelled
    prof = profiles_from_frames(readings, systems, resolution="15min", fill="pvlib")
    pd.testing.assert_frame_equal(readings, before)
    ref = _reference_energy(readings, 900)
    measured = prof[prof["source"] == "measured"]
    for row in measured.itertuples():
        energy, covered = ref[row.ts]
        assert covered == pytest.approx(900.0, abs=1e-6)
        assert row.e_wh == pytest.approx(energy, abs=1e-9)
        assert row.coverage == pytest.approx(1.0)
    # and every interval's coverage is the reference's covered share
    for row in prof.itertuples():
        covered = ref.get(row.ts, (0.0, 0.0))[1]  # intervals past the last span: none
        assert row.coverage == pytest.approx(covered / 900.0, abs=1e-9)

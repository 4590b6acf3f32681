"""Metrics on tiny arrays, each expected value worked out by hand in the comments.

Tolerances: the inputs are short decimal fractions, so results differ from the hand values only by
binary rounding of a few additions (rel 1e-12).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpvbench.simulate.metrics import (
    bes_metrics,
    energy_metrics,
    exchange_metrics,
    loading_metrics,
    reactive_metrics,
    voltage_metrics,
)

approx = lambda x: pytest.approx(x, rel=1e-12, abs=1e-15)  # noqa: E731


def test_voltage_metrics_by_hand():
    # 2 steps x 3 buses; bus 0 is the slack
    vm = np.array([[1.00, 1.05, 1.12], [1.00, 0.95, 0.89]])
    got = voltage_metrics(vm, vm[:, 0])
    # VM: mean of step means (1.0567, 0.9467) -> (3.17/3 + 2.84/3)/2 = 6.01/6
    assert got["vm_mean_pu"] == approx(6.01 / 6)
    assert got["vm_min_pu"] == approx(0.89) and got["vm_max_pu"] == approx(1.12)
    assert got["en50160_over_count"] == 1  # 1.12
    assert got["en50160_under_count"] == 1  # 0.89
    # rises over slack: 0.05, 0.12 (> 0.03 both), -0.05, -0.11
    assert got["vde4105_rise_count"] == 2
    assert got["vde4105_rise_max_pu"] == approx(0.12)


def test_voltage_metrics_ignore_out_of_service_buses():
    vm = np.array([[1.0, np.nan, 1.02], [1.0, np.nan, 1.04]])
    got = voltage_metrics(vm, np.ones(2))
    assert got["vm_mean_pu"] == approx((1.01 + 1.02) / 2)
    assert got["vde4105_rise_count"] == 1  # 0.04 only


def test_loading_metrics_by_hand():
    line_loading = np.array([[50.0, 110.0], [30.0, 70.0], [101.0, 120.0]])
    line_pl = np.array([[0.001, 0.002], [0.0005, 0.0005], [0.003, 0.004]])
    trafo_loading = np.array([[40.0], [20.0], [60.0]])
    trafo_pl = np.array([[0.01], [0.02], [0.03]])
    got = loading_metrics(line_loading, line_pl, trafo_loading, trafo_pl, step_hours=0.25)
    # GL: lines 0.011 + trafo 0.06 = 0.071 MW summed over steps; energy x 0.25 h
    assert got["gl_mw"] == approx(0.071)
    assert got["gl_mwh"] == approx(0.071 * 0.25)
    # LL: step means 80, 50, 110.5 -> 240.5 / 3; TL: 40
    assert got["ll_mean_percent"] == approx(240.5 / 3)
    assert got["tl_mean_percent"] == approx(40.0)
    # most loaded line per step: 110, 70, 120 -> 100; one trafo: its mean, 40
    assert got["ll_peak_mean_percent"] == approx(100.0)
    assert got["tl_peak_mean_percent"] == approx(40.0)
    # overloads: 110, 101, 120 -> 3 line-steps in 2 steps = 0.5 h
    assert got["line_overload_count"] == 3
    assert got["line_overload_hours"] == approx(0.5)
    assert got["trafo_overload_count"] == 0 and got["trafo_overload_hours"] == 0.0
    assert got["line_loading_max_percent"] == 120.0 and got["trafo_loading_max_percent"] == 60.0


def test_exchange_metrics_reverse_flow():
    p = np.array([[0.02], [-0.01], [-0.03], [0.0]])
    got = exchange_metrics(p, step_hours=0.25)
    assert got["reverse_flow_mwh"] == approx(0.04 * 0.25)
    assert got["reverse_flow_hours"] == approx(0.5)


def test_reactive_metrics_only_controlled_inverters():
    sgen_q = np.array([[0.001, -0.002, 0.5], [-0.003, 0.0, 0.5]])  # third sgen: MPV, not controlled
    storage_q = np.array([[0.004], [-0.004]])
    got = reactive_metrics(
        sgen_q,
        storage_q,
        sgen_mask=np.array([True, True, False]),
        storage_mask=np.array([True]),
        step_hours=0.25,
    )
    assert got["q_pv_mvarh"] == approx(0.006 * 0.25)
    assert got["q_bes_mvarh"] == approx(0.008 * 0.25)


def test_energy_metrics_self_consumption_and_sufficiency():
    # step 0 (night): load 3, no generation, BES discharges 1 -> demand 2 (import 2)
    # step 1 (noon):  load 1, PV 2 + MPV 2, BES charges 1 -> demand 1 + 1 - 4 = -2 (export 2)
    load = np.array([[1.0, 2.0], [0.5, 0.5]])
    sgen = np.array([[0.0, 0.0], [2.0, 2.0]])
    storage = np.array([[-1.0], [1.0]])
    got = energy_metrics(load, sgen, storage, mpv_mask=np.array([False, True]), step_hours=1.0)
    assert got["load_mwh"] == approx(4.0)
    assert got["generation_mwh"] == approx(4.0)
    assert got["pv_mwh"] == approx(2.0) and got["mpv_mwh"] == approx(2.0)
    assert got["import_mwh"] == approx(2.0) and got["export_mwh"] == approx(2.0)
    assert got["self_consumption"] == approx(1 - 2 / 4)  # 2 of 4 MWh used inside the grid
    assert got["self_sufficiency"] == approx(1 - 2 / 4)  # 2 of 4 MWh of load covered inside


def test_energy_metrics_without_generation_is_nan_self_consumption():
    got = energy_metrics(
        np.ones((2, 1)),
        np.zeros((2, 0)),
        np.zeros((2, 0)),
        mpv_mask=np.zeros(0, bool),
        step_hours=1,
    )
    assert math.isnan(got["self_consumption"])
    assert got["self_sufficiency"] == 0.0


def test_bes_metrics_cycles():
    p_cha = np.array([[0.004, 0.0], [0.002, 0.002]])
    p_dis = np.array([[0.0, 0.001], [0.0, 0.0]])
    got = bes_metrics(p_cha, p_dis, np.array([0.01, 0.002]), step_hours=0.25)
    assert got["bes_charged_mwh"] == approx(0.008 * 0.25)
    assert got["bes_discharged_mwh"] == approx(0.001 * 0.25)
    # (0.002 + 0.00025) / (2 * 0.012)
    assert got["bes_cycles"] == approx(0.00225 / 0.024)
    assert (
        bes_metrics(np.zeros((2, 0)), np.zeros((2, 0)), np.zeros(0), step_hours=1)["bes_cycles"]
        == 0.0
    )


def test_mpv_voltage_rise_by_hand():
    from mpvbench.simulate.metrics import mpv_voltage_rise

    base = np.array([[1.00, 0.99, np.nan], [1.00, 0.98, np.nan]])
    vm = np.array([[1.01, 1.025, np.nan], [1.00, 1.012, np.nan]])
    out = mpv_voltage_rise(vm, base)
    # rises: 0.01, 0.035 | 0.00, 0.032: two above 3 %, the largest at step 0, bus 1
    assert out["mpv_rise_max_pu"] == pytest.approx(0.035, abs=1e-12)
    assert out["mpv_rise_count"] == 2
    assert (out["mpv_rise_step"], out["mpv_rise_bus"]) == (0, 1)
    empty = mpv_voltage_rise(np.full((1, 2), np.nan), np.ones((1, 2)))
    assert np.isnan(empty["mpv_rise_max_pu"]) and empty["mpv_rise_bus"] == -1

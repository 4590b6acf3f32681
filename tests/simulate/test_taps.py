"""Transformer taps are in force in every grid, in both engines.

pandapower >= 3 applies a tap only where ``tap_changer_type`` is set, and simbench leaves it
empty, so a reference run through the same pandapower would share the defect. The witnesses here
do not share it:

* a hand calculation: with no load, no generation and no shunt elements (transformer magnetising
  branch and line charging removed) no current flows, so the LV busbar sits at the slack voltage
  divided by the off-nominal tap ratio, ``1.025 / (1 + tap_pos * 2.5 %)`` on every SimBench LV
  grid (HV-side tap, 20/0.4 kV rated like the buses). Both solvers converge to 1e-10 MVA, so the
  voltage is exact to ~1e-10 pu; 1e-9 pu is asserted, 2.5e7 times smaller than one tap step;
* pandapower 2.14 (the version the paper's published code pins, which applies ``tap_pos``
  without a changer type), recorded by ``scripts/reference_pandapower2.py`` in
  ``data/pandapower2_simbench_lv.json``: one static power flow per grid. Newton-Raphson to
  1e-10 MVA in both versions gives the same solution to ~1e-9 pu on these grids; 1e-7 pu is
  asserted (a tap step is 0.025 pu);
* pandapower 3 on a net whose transformer table sets ``tap_changer_type = "Ratio"`` explicitly
  (not through mpvbench), on sampled steps of the year (tests/simulate/test_engine.py does the
  same for every Q control mode).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandapower as pp
import pytest

from mpvbench.errors import ConfigError
from mpvbench.simulate.config import QControlConfig, ScenarioConfig
from mpvbench.simulate.engine import ControlledInverters, Injections, solve_timeseries
from mpvbench.simulate.grids import (
    SIMBENCH_LV_GRIDS,
    apply_tap_changer_types,
    load_grid,
    set_tap_pos,
)

DATA = Path(__file__).parent / "data" / "pandapower2_simbench_lv.json"
#: SimBench's own tap positions (simbench issue #69; the grids' Trafo.csv)
TAP_POS = {"rural1": 1, "rural2": -1, "rural3": -1, "semiurb4": 0, "semiurb5": 0, "urban6": -1}
CODES = [f"{g}--2-sw" for g in SIMBENCH_LV_GRIDS]
V_SLACK_PU = 1.025  # SimBench ext_grid vm_pu of every LV grid
TAP_STEP = 0.025  # tap_step_percent 2.5, HV side


def _zero_injections(net, n_steps: int = 2) -> Injections:
    return Injections(
        load_p_mw=np.zeros((n_steps, len(net.load))),
        load_q_mvar=np.zeros((n_steps, len(net.load))),
        sgen_p_mw=np.zeros((n_steps, len(net.sgen))),
        storage_p_mw=np.zeros((n_steps, len(net.storage))),
    )


def _without_shunts(net):
    """No magnetising branch, no line charging: at no load no current flows anywhere."""
    net.trafo["i0_percent"] = 0.0
    net.trafo["pfe_kw"] = 0.0
    net.line["c_nf_per_km"] = 0.0
    net.line["g_us_per_km"] = 0.0
    return net


@pytest.mark.parametrize("code", CODES)
def test_grids_load_with_their_simbench_tap_typed(code):
    net = load_grid(code)
    grid = code.split("-")[2]
    assert net.trafo.tap_pos.tolist() == [TAP_POS[grid]]
    assert net.trafo.tap_changer_type.tolist() == ["Ratio"]


@pytest.mark.parametrize("engine", ["batched", "runpp"])
@pytest.mark.parametrize("code", CODES)
def test_no_load_voltage_is_slack_over_tap_ratio(code, engine):
    net = _without_shunts(load_grid(code))
    grid = code.split("-")[2]
    expected = V_SLACK_PU / (1.0 + TAP_POS[grid] * TAP_STEP)
    res = solve_timeseries(
        net,
        _zero_injections(net),
        qcontrol=QControlConfig(mode="none"),
        controlled=ControlledInverters.from_net(net),
        engine=engine,
    )
    lv = net.bus.vn_kv.to_numpy() < 1.0
    assert np.max(np.abs(res.vm_pu[:, lv] - expected)) <= 1e-9
    if TAP_POS[grid]:  # the defect this guards against: the tap ignored, LV at the slack voltage
        assert abs(expected - V_SLACK_PU) > 0.02


def test_tap_override_moves_the_no_load_voltage_by_one_step_each():
    for tap in (-2, 0, 2):
        net = _without_shunts(load_grid("1-LV-rural1--2-sw"))
        set_tap_pos(net, tap)
        res = solve_timeseries(
            net,
            _zero_injections(net, 1),
            qcontrol=QControlConfig(mode="none"),
            controlled=ControlledInverters.from_net(net),
        )
        lv = net.bus.vn_kv.to_numpy() < 1.0
        np.testing.assert_allclose(res.vm_pu[0, lv], V_SLACK_PU / (1 + tap * TAP_STEP), atol=1e-9)


def test_tap_override_outside_the_range_is_refused():
    net = load_grid("1-LV-rural1--2-sw")
    with pytest.raises(ConfigError, match=r"outside the tap range -2 \.\. 2"):
        set_tap_pos(net, 3)


@pytest.mark.parametrize("code", CODES)
def test_static_power_flow_matches_pandapower_2(code):
    """Both engines on SimBench's static values against pandapower 2.14's recorded voltages."""
    ref = json.loads(DATA.read_text())["grids"][code]
    net = load_grid(code)
    assert list(net.bus.index) == ref["bus"]
    inj = Injections(
        load_p_mw=net.load.p_mw.to_numpy()[None, :] * 1.0,
        load_q_mvar=net.load.q_mvar.to_numpy()[None, :] * 1.0,
        sgen_p_mw=net.sgen.p_mw.to_numpy()[None, :] * 1.0,
        storage_p_mw=net.storage.p_mw.to_numpy()[None, :] * 1.0,
    )
    for engine in ("batched", "runpp"):
        res = solve_timeseries(
            net,
            inj,
            qcontrol=QControlConfig(mode="none"),
            controlled=ControlledInverters.from_net(net),
            engine=engine,
            tol_mva=1e-10,
        )
        assert np.max(np.abs(res.vm_pu[0] - np.asarray(ref["vm_pu"]))) <= 1e-7, engine
        assert abs(res.trafo_loading_percent[0, 0] - ref["trafo_loading_percent"]) <= 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("code", CODES)
def test_sampled_steps_match_pandapower_with_the_type_set_by_hand(code):
    import simbench as sb

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = sb.get_simbench_net(code)
        prof = sb.get_absolute_values(ref, profiles_instead_of_study_cases=True)
    ref.trafo["tap_changer_type"] = "Ratio"  # by hand, not through mpvbench
    rng = np.random.default_rng(7)
    steps = np.sort(rng.choice(len(prof[("load", "p_mw")]), 6, replace=False))
    inj = Injections(
        load_p_mw=prof[("load", "p_mw")].to_numpy()[steps],
        load_q_mvar=prof[("load", "q_mvar")].to_numpy()[steps],
        sgen_p_mw=prof[("sgen", "p_mw")].to_numpy()[steps],
        storage_p_mw=(
            prof[("storage", "p_mw")].to_numpy()[steps]
            if len(ref.storage)
            else np.zeros((len(steps), 0))
        ),
    )
    net = load_grid(code)
    res = solve_timeseries(
        net,
        inj,
        qcontrol=QControlConfig(mode="none"),
        controlled=ControlledInverters.from_net(net),
    )
    for t in range(len(steps)):
        ref.load["p_mw"], ref.load["q_mvar"] = inj.load_p_mw[t], inj.load_q_mvar[t]
        ref.sgen["p_mw"], ref.sgen["q_mvar"] = inj.sgen_p_mw[t], 0.0
        ref.storage["p_mw"], ref.storage["q_mvar"] = inj.storage_p_mw[t], 0.0
        pp.runpp(ref, calculate_voltage_angles=True, init="dc", tolerance_mva=1e-10)
        assert np.max(np.abs(res.vm_pu[t] - ref.res_bus.vm_pu.to_numpy())) <= 1e-6


def test_json_grid_without_the_field_gets_its_tap_applied(tmp_path):
    """A grid saved by a tool that does not know tap_changer_type (column absent or empty)."""
    net = pp.create_empty_network()
    hv = pp.create_bus(net, vn_kv=20.0)
    lv = pp.create_bus(net, vn_kv=0.4)
    pp.create_ext_grid(net, hv, vm_pu=1.0)
    pp.create_transformer_from_parameters(
        net, hv, lv, sn_mva=0.4, vn_hv_kv=20.0, vn_lv_kv=0.4, vkr_percent=1.0, vk_percent=4.0,
        pfe_kw=0.0, i0_percent=0.0, tap_side="lv", tap_pos=-2, tap_neutral=0, tap_min=-2,
        tap_max=2, tap_step_percent=2.5,
    )  # fmt: skip
    pp.create_load(net, lv, p_mw=0.0)
    net.trafo = net.trafo.drop(columns=["tap_changer_type"])
    path = tmp_path / "feeder.json"
    pp.to_json(net, str(path))
    loaded = load_grid(path)
    assert loaded.trafo.tap_changer_type.tolist() == ["Ratio"]
    pp.runpp(loaded)
    # an LV-side tap scales the LV winding's rated voltage by (1 + tap * step) = 0.95; at no load
    # (no shunts) the LV bus sits at 1.0 pu * 0.95
    assert loaded.res_bus.vm_pu.at[lv] == pytest.approx(0.95, abs=1e-9)


def test_a_type_the_grid_sets_is_kept():
    net = load_grid("1-LV-rural1--2-sw")
    net.trafo["tap_changer_type"] = "Ideal"
    assert apply_tap_changer_types(net) == []
    assert net.trafo.tap_changer_type.tolist() == ["Ideal"]


def test_scenario_option_is_validated_and_applied():
    from mpvbench.simulate.scenario import build_scenario

    cfg = ScenarioConfig(scenario_id="t", n_steps=4, beta=0.0, trafo_tap_pos=-2)
    sc = build_scenario(cfg)
    assert sc.net.trafo.tap_pos.tolist() == [-2.0]
    with pytest.raises(ConfigError, match="trafo_tap_pos"):
        build_scenario(ScenarioConfig(scenario_id="t", n_steps=4, beta=0.0, trafo_tap_pos=5))

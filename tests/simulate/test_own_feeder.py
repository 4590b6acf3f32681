"""Own feeders: pandapower's LV benchmark networks, and one MATPOWER conversion, through a study.

Each grid is saved with ``pandapower.to_json`` (as a planner would export it) and given to a
study as ``grid = "<file>.json"``; none of them has batteries or PV, so the study places one BES
(5 kW / 10 kWh) at every feeder end (``[base.batteries] placement = "feeder_ends"``) with the
paper's PV system at each BES bus, and MPVs at every load bus. Loads take BDEW H0 at 3500 kWh/a,
a typical German household, so that the MPVs and PV make a midday surplus that PV-BES-2 charges
from and the evening deficit discharges. Q(V) runs with a narrow dead band (0.995-1.005 pu) so
that the PV and BES inverters exchange reactive power at every voltage these grids reach: a wide
band would leave q at 0 and the comparison blind to the reactive power.
"""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pandas as pd
import pytest

from mpvbench.errors import ConfigError
from mpvbench.simulate import run_study
from mpvbench.simulate.config import StudyConfig
from mpvbench.simulate.topology import check_study_grid, feeder_ends
from mpvbench.simulate.zones import feeder_zones


def _dickert():
    return pn.create_dickert_lv_network(
        feeders_range="middle", linetype="C&OHL", customer="multiple", case="average"
    )


def _matpower(tmp_path):
    """Kerber's Landnetz written to a MATPOWER case file and read back (pandapower.converter)."""
    from pandapower.converter.matpower import from_mpc, to_mpc

    path = tmp_path / "kerber.mat"
    to_mpc(pn.create_kerber_landnetz_freileitung_1(), str(path), init="flat")
    return from_mpc(str(path), f_hz=50)


FEEDERS = {
    "cigre_lv": lambda tmp: pn.create_cigre_network_lv(),
    "kerber_landnetz_freileitung_1": lambda tmp: pn.create_kerber_landnetz_freileitung_1(),
    "kerber_vorstadtnetz_kabel_1": lambda tmp: pn.create_kerber_vorstadtnetz_kabel_1(),
    "dickert_lv": lambda tmp: _dickert(),
    "kerber_landnetz_via_matpower": _matpower,
}
START = "2016-07-20T08:00:00+00:00"  # 10:00 local time, a Wednesday
N_STEPS = 48  # to 22:00 local: the midday surplus and the evening deficit


def _study(grid: str) -> StudyConfig:
    return StudyConfig(
        name="own-feeder",
        seed=5,
        base={
            "grid": grid,
            "start": START,
            "n_steps": N_STEPS,
            "beta": 1.0,
            "strategy": "PV-BES-2",
            "qcontrol": {
                "mode": "qv",
                "v1_pu": 0.95,
                "v2_pu": 1.0,
                "v3_pu": 1.0,
                "v4_pu": 1.05,
            },
            "loads": {"source": "bdew", "annual_kwh": 3500.0},
            "batteries": {"placement": "feeder_ends", "p_kw": 5.0, "e_kwh": 10.0},
        },
    )


@pytest.fixture(scope="module", params=sorted(FEEDERS))
def feeder_run(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(request.param)
    path = tmp / f"{request.param}.json"
    pp.to_json(FEEDERS[request.param](tmp), str(path))
    return request.param, run_study(_study(str(path)), out=tmp / "results", progress=False)


@pytest.mark.slow
def test_every_step_agrees_with_pandapower(feeder_run):
    """Every step of the saved grid, re-run with pandapower's Newton-Raphson, gives the same voltages.

    The element table holds each step's P and the Q the engine's Q(V) fixed point found; with
    those written into the saved grid, ``runpp`` (tolerance 1e-10 MVA) must reach the engine's
    voltages (solved to 1e-10 MVA) to 1e-6 pu, the issue's bound. Guards keep the check from
    being blind: the batteries charge and discharge, PV and BES inverters exchange reactive power.
    """
    name, result = feeder_run
    sid = result.scenarios.scenario_id.iloc[0]
    net0 = result.grid(sid)
    element = result.element[result.element.scenario_id == sid]
    bus = result.bus[result.bus.scenario_id == sid]
    assert (net0.storage.type == "BES").sum() == len(net0.storage) > 0
    bes = element[element.element_type == "bes"]
    assert bes.p_mw.max() > 1e-4 and bes.p_mw.min() < -1e-4, name  # charges and discharges
    assert element[element.element_type == "pv"].q_mvar.abs().max() > 1e-5, name
    assert bes.q_mvar.abs().max() > 1e-5, name
    assert (element[element.element_type == "mpv"].q_mvar == 0).all()
    worst = 0.0
    for step in range(N_STEPS):
        net = copy.deepcopy(net0)
        el = element[element.step == step]
        for kind, table in (("load", "load"), ("pv", "sgen"), ("mpv", "sgen"), ("bes", "storage")):
            rows = el[el.element_type == kind].set_index("element")
            net[table].loc[rows.index, "p_mw"] = rows.p_mw
            net[table].loc[rows.index, "q_mvar"] = rows.q_mvar
        pp.runpp(net, algorithm="nr", tolerance_mva=1e-10, calculate_voltage_angles=True)
        ours = bus[bus.step == step].set_index("bus").vm_pu
        diff = np.abs(net.res_bus.vm_pu.loc[ours.index].to_numpy() - ours.to_numpy())
        worst = max(worst, float(diff.max()))
    assert worst < 1e-6, (name, worst)


@pytest.mark.slow
def test_results_name_where_the_powers_came_from(feeder_run):
    name, result = feeder_run
    row = result.scenarios.iloc[0]
    net = result.grid(row.scenario_id)
    assert row.load_sources == f"bdew:H0={len(net.load)}"
    assert row.load_annual_kwh == pytest.approx(3500.0 * len(net.load))
    n_pv = int((net.sgen.type == "PV").sum())
    assert n_pv == len(net.storage) and row.sgen_sources == f"pvlib={n_pv}"
    assert row.mpv_reference_profiles.startswith("simbench:")
    assert row.n_mpv == net.load.bus.nunique()
    m = result.metrics.iloc[0]
    assert np.isfinite([m.vm_max_pu, m.gl_mwh, m.ll_mean_percent, m.tl_mean_percent]).all()
    # one BES per feeder end: the zones of the saved grid, recomputed, give the same ends
    zones = feeder_zones(net)
    assert sorted(net.storage.bus) == sorted(feeder_ends(net, zones))


def test_the_four_networks_and_the_conversion_pass_the_checks(tmp_path):
    for name, make in FEEDERS.items():
        net = make(tmp_path)
        check_study_grid(net, name=name)
        zones = feeder_zones(net)
        ends = feeder_ends(net, zones)
        assert len(ends) == len({z for z in zones if z >= 0} & set(zones[net.load.bus]))


# --- what is refused up front -----------------------------------------------------------------------


def _tiny():
    net = pp.create_empty_network()
    b = [pp.create_bus(net, 0.4, name=f"b{k}") for k in range(4)]
    pp.create_ext_grid(net, b[0])
    for u, v in ((0, 1), (1, 2), (2, 3)):
        pp.create_line(net, b[u], b[v], 0.05, "NAYY 4x50 SE")
    pp.create_load(net, b[3], p_mw=0.004, name="house")
    return net


def test_no_slack_is_named():
    net = _tiny()
    net.ext_grid.drop(net.ext_grid.index, inplace=True)
    with pytest.raises(ConfigError, match="grid tiny: no slack: net.ext_grid"):
        check_study_grid(net, name="grid tiny")


def test_two_slacks_are_named():
    net = _tiny()
    pp.create_ext_grid(net, 2, name="second")
    with pytest.raises(ConfigError, match=r"2 slacks \(ext_grid 0, ext_grid 1 \('second'\)\)"):
        check_study_grid(net)


def test_a_mesh_is_named_by_its_buses():
    net = _tiny()
    pp.create_line(net, 3, 1, 0.05, "NAYY 4x50 SE")
    with pytest.raises(ConfigError, match=r"meshed part .* loop 1 - 2 - 3 - 1 of buses"):
        check_study_grid(net)
    # an open switch on the closing line makes it radial again
    pp.create_switch(net, 3, element=len(net.line) - 1, et="l", closed=False)
    check_study_grid(net)


def test_parallel_cables_are_no_mesh():
    net = _tiny()
    pp.create_line(net, 1, 2, 0.05, "NAYY 4x50 SE")
    check_study_grid(net)


def test_loads_without_buses_or_supply_are_named():
    net = _tiny()
    net.load.loc[0, "bus"] = 99
    with pytest.raises(ConfigError, match=r"load 0 \('house'\) at bus 99: no such bus"):
        check_study_grid(net)
    net = _tiny()
    pp.create_bus(net, 0.4)
    pp.create_load(net, 4, p_mw=0.001, name="shed")
    with pytest.raises(
        ConfigError, match=r"load 1 \('shed'\) at bus 4: not connected to the slack"
    ):
        check_study_grid(net)


def test_study_refuses_a_bad_grid_before_running(tmp_path):
    net = _tiny()
    pp.create_line(net, 3, 0, 0.05, "NAYY 4x50 SE")
    path = tmp_path / "meshed.json"
    pp.to_json(net, str(path))
    with pytest.raises(ConfigError, match="meshed part"):
        run_study(_study(str(path)), out=tmp_path / "res", progress=False)
    assert not (tmp_path / "res").exists()


def test_pide_conventions_refuse_a_grid_without_simbench(tmp_path):
    path = tmp_path / "tiny.json"
    pp.to_json(_tiny(), str(path))
    study = StudyConfig(base={"grid": str(path), "conventions": "pide", "n_steps": 4})
    with pytest.raises(ConfigError, match="conventions 'pide': grid .* is no SimBench grid"):
        run_study(study, progress=False)


def test_simbench_loads_on_a_grid_without_them_are_refused(tmp_path):
    path = tmp_path / "tiny.json"
    pp.to_json(_tiny(), str(path))
    study = StudyConfig(base={"grid": str(path), "n_steps": 4, "loads": {"source": "simbench"}})
    with pytest.raises(ConfigError, match="loads.source 'simbench'.*has no SimBench profiles"):
        run_study(study, progress=False)


def test_cli_prints_one_error_line(tmp_path):
    from click.testing import CliRunner

    from mpvbench.cli import cli

    net = _tiny()
    net.ext_grid.drop(net.ext_grid.index, inplace=True)
    grid = tmp_path / "noslack.json"
    pp.to_json(net, str(grid))
    study = tmp_path / "study.toml"
    study.write_text(f'[base]\ngrid = "{grid}"\nn_steps = 4\n', encoding="utf-8")
    res = CliRunner().invoke(cli, ["simulate", str(study), "--out", str(tmp_path / "out")])
    assert res.exit_code != 0
    lines = [ln for ln in res.output.splitlines() if ln.startswith("Error:")]
    assert lines and "no slack" in lines[0] and "Traceback" not in res.output


def test_pv_systems_are_modelled_at_their_buses(tmp_path):
    """Household PV given per bus: a south and an east system at the tiny feeder's end.

    The modelled power is the pvlib clear-sky chain per kWp times kWp (checked against
    :func:`clearsky_per_kwp_w` directly) and the east system peaks before the south one.
    """
    from mpvbench.simulate.household_pv import clearsky_per_kwp_w
    from mpvbench.simulate.scenario import build_scenario

    grid = tmp_path / "tiny.json"
    pp.to_json(_tiny(), str(grid))
    systems = tmp_path / "pv.csv"
    systems.write_text(
        "bus,kwp,tilt_deg,azimuth_deg,name\n3,6.0,30,180,south\nb2,4.0,30,90,east\n",
        encoding="utf-8",
    )
    study = StudyConfig(
        base={
            "grid": str(grid),
            "start": "2016-06-21",
            "n_steps": 96,
            "beta": 0.0,
            "loads": {"source": "bdew"},
            "pv": {"systems": str(systems)},
        }
    )
    scenario = build_scenario(study.scenarios()[0])
    sgen = scenario.net.sgen
    south = int(sgen.index[sgen.name == "south"][0])
    east = int(sgen.index[sgen.name == "east"][0])
    assert sgen.at[east, "bus"] == 2 and sgen.at[south, "bus"] == 3
    p = scenario.injections.sgen_p_mw
    expected = clearsky_per_kwp_w(
        scenario.timestamps,
        latitude_deg=48.8922,
        longitude_deg=8.6946,
        tilt_deg=30,
        azimuth_deg=180,
    )
    np.testing.assert_allclose(p[:, south], expected * 6.0 / 1e6, rtol=1e-12)
    assert p[:, south].max() > 0.6 * 6.0 / 1000  # a clear June day: > 0.6 kW/kWp at noon
    assert np.argmax(p[:, east]) < np.argmax(p[:, south])
    assert scenario.controlled.sgen_mask[[south, east]].all()  # Q-controlled like SimBench PV


def test_pv_systems_file_errors_name_row_and_field(tmp_path):
    from mpvbench.simulate.household_pv import read_pv_systems

    bad = tmp_path / "pv.csv"
    bad.write_text("bus,kwp,tilt_deg,azimuth_deg\n3,6,30,180\n3,-1,30,180\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"pv.systems .*pv.csv: row 3, field kwp: '-1'"):
        read_pv_systems(bad, _tiny())
    bad.write_text("bus,kwp,tilt_deg,azimuth_deg\n7,6,30,180\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="row 2, field bus: the grid has no bus '7'"):
        read_pv_systems(bad, _tiny())


def test_given_buses_get_the_batteries(tmp_path):
    from mpvbench.simulate.scenario import build_scenario

    grid = tmp_path / "tiny.json"
    pp.to_json(_tiny(), str(grid))
    study = StudyConfig(
        base={
            "grid": str(grid),
            "n_steps": 4,
            "loads": {"source": "bdew"},
            "batteries": {"placement": "buses", "buses": [2, 3], "p_kw": 3.0, "e_kwh": 6.0},
        }
    )
    net = build_scenario(study.scenarios()[0]).net
    assert net.storage.bus.tolist() == [2, 3]
    assert net.storage.max_e_mwh.tolist() == [0.006, 0.006]
    assert (-net.storage.min_p_mw).tolist() == [0.003, 0.003]
    bad = dataclasses_replace_buses(study, [9])
    with pytest.raises(ConfigError, match="batteries.buses: no bus 9"):
        build_scenario(bad.scenarios()[0])


def dataclasses_replace_buses(study: StudyConfig, buses) -> StudyConfig:
    base = study.to_dict()["base"]
    base["batteries"]["buses"] = buses
    return StudyConfig(base=base)


def test_timestamps_of_a_feeder_are_the_study_steps(tmp_path):
    from mpvbench.simulate.scenario import build_scenario

    grid = tmp_path / "tiny.json"
    pp.to_json(_tiny(), str(grid))
    study = StudyConfig(base={"grid": str(grid), "start": START, "n_steps": 8})
    scenario = build_scenario(study.scenarios()[0])
    assert scenario.timestamps[0] == pd.Timestamp(START)
    assert (np.diff(scenario.timestamps.asi8) == 900 * 10**9).all()


def test_feeder_options_round_trip_through_the_study_file(tmp_path):
    from mpvbench.simulate.config import load_study

    study = StudyConfig(
        base={
            "loads": {"source": "bdew", "bdew_profile": "G1", "state": "none", "cos_phi": 0.9},
            "pv": {"systems": "pv.csv", "latitude_deg": 52.5},
            "batteries": {"placement": "buses", "buses": [4, 7], "p_kw": 3.0},
        },
        sweep={"loads.annual_kwh": [2500.0, 4000.0]},
    )
    path = tmp_path / "study.toml"
    path.write_text(study.to_toml(), encoding="utf-8")
    back = load_study(path)
    assert back == study
    assert back.base.loads.state is None and back.base.batteries.buses == (4, 7)
    assert [s.loads.annual_kwh for s in back.scenarios()] == [2500.0, 4000.0]


@pytest.mark.parametrize(
    ("base", "message"),
    [
        ({"loads": {"annual_kwh": 1.0, "energy_column": "e"}}, "at most one annual-energy rule"),
        ({"loads": {"state": "XY"}}, "loads.state: must be a German state code"),
        ({"loads": {"bdew_profile": "H1"}}, "loads.bdew_profile: must be one of"),
        ({"loads": {"source": "table"}}, "loads.table: source 'table' needs a table file"),
        ({"batteries": {"placement": "buses"}}, "batteries.buses: placement 'buses' needs"),
        ({"batteries": {"buses": [1]}}, "batteries.buses: used only with placement 'buses'"),
        ({"batteries": {"p_kw": 0}}, r"batteries.p_kw: must be in \(0, inf\]"),
        ({"pv": {"systems": "a.csv", "table": "b.csv"}}, "pv.systems, table: give PV systems"),
    ],
)
def test_feeder_options_are_validated(base, message):
    with pytest.raises(ConfigError, match=message):
        StudyConfig(base=base)


def test_bdew_options_on_simbench_loads_are_not_ignored_in_silence():
    study = StudyConfig(
        base={"grid": "1-LV-rural1--0-sw", "n_steps": 4, "loads": {"annual_kwh": 3000}}
    )
    with pytest.raises(ConfigError, match="loads.annual_kwh: grid '1-LV-rural1--0-sw' keeps its"):
        run_study(study, progress=False)


def test_bdew_loads_on_a_simbench_grid_keep_its_pv_profiles():
    """``loads.source = "bdew"`` replaces only the loads of a SimBench grid: every load draws the
    H0 shape times 3500 kWh/a, every SimBench PV sgen keeps its SimBench profile value."""
    from mpvbench.simulate.grids import grid_profiles, load_grid, step_index
    from mpvbench.simulate.loads import bdew_power_kw_per_kwh
    from mpvbench.simulate.scenario import build_scenario

    code = "1-LV-rural1--0-sw"
    study = StudyConfig(
        base={
            "grid": code,
            "start": START,
            "n_steps": 8,
            "beta": 0.0,
            "loads": {"source": "bdew", "annual_kwh": 3500.0},
        }
    )
    scenario = build_scenario(study.scenarios()[0])
    h0 = bdew_power_kw_per_kwh("H0", scenario.timestamps, state="BW") * 3500.0 / 1000.0
    np.testing.assert_allclose(
        scenario.injections.load_p_mw, np.tile(h0[:, None], (1, len(scenario.net.load))), rtol=1e-12
    )
    net = load_grid(code)
    ref = grid_profiles(net, start_step=step_index(START, n_steps=8), n_steps=8)
    n = len(net.sgen)  # the grid's own PV; the PV at BES buses follow (none in configuration 0)
    np.testing.assert_array_equal(scenario.injections.sgen_p_mw[:, :n], ref["sgen_p_mw"])
    assert scenario.info["load_sources"] == {"bdew:H0": len(net.load)}


def test_pv_profiles_from_a_table_are_used_as_given(tmp_path):
    """A PV unit of the grid file whose profile the study gives (``pv.table``): its power is the
    table's kW / 1000 at every step; the unit the table does not name is modelled with pvlib."""
    from mpvbench.simulate.scenario import build_scenario

    net = _tiny()
    pp.create_sgen(net, 3, p_mw=0.004, name="roof", type="PV")
    pp.create_sgen(net, 2, p_mw=0.003, name="garage", type="PV")
    grid = tmp_path / "tiny.json"
    pp.to_json(net, str(grid))
    steps = pd.date_range(START, periods=6, freq="15min")
    table = tmp_path / "pv.csv"
    kw = [0.5, 1.25, 2.0, 2.75, 3.5, 3.9]
    pd.DataFrame({"ts": [s.isoformat() for s in steps], "roof [kW]": kw}).to_csv(table, index=False)
    study = StudyConfig(
        base={
            "grid": str(grid),
            "start": START,
            "n_steps": 6,
            "beta": 0.0,
            "loads": {"source": "bdew"},
            "pv": {"table": str(table)},
        }
    )
    scenario = build_scenario(study.scenarios()[0])
    np.testing.assert_array_equal(scenario.injections.sgen_p_mw[:, 0], np.array(kw) / 1000)
    assert scenario.info["sgen_sources"] == {"pvlib": 1, "table": 1}
    assert scenario.injections.sgen_p_mw[:, 1].min() > 0  # mid-morning in July


def test_cli_says_where_the_loads_came_from(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from mpvbench.cli import cli

    grid = tmp_path / "tiny.json"
    pp.to_json(_tiny(), str(grid))
    study = tmp_path / "study.toml"
    study.write_text(
        f'[base]\ngrid = "{grid}"\nn_steps = 4\n\n[base.loads]\nsource = "bdew"\n', encoding="utf-8"
    )
    monkeypatch.setenv("MPVBENCH_STORE", str(tmp_path / "no-store"))
    res = CliRunner().invoke(
        cli,
        ["simulate", str(study), "--out", str(tmp_path / "out")],
    )
    assert res.exit_code == 0, res.output
    assert "Loads: bdew:H0=1" in res.output
    assert "MPV profiles without a store: simbench:" in res.output

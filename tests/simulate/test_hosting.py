"""Hosting capacity (mpvbench.simulate.hosting): answers known by construction, and the search.

The grid of the known-answer tests is one feeder built here with pandapower: an MV slack, one
MV/LV transformer, one feeder line to a node F, and N = 10 houses on 1 m service cables from F,
each with an equal load. Every MPV's current flows through the transformer and the feeder, so the
voltage at F for k MPVs is the exact two-bus AC solution across the series impedance
Z = Z_trafo + Z_feeder with the net power at F (N loads minus k MPVs), and the loading of the
feeder and of the transformer follows from that current: a hand formula (`receiving_kv`), with no
placement dependence, so every placement must return the same k.

The grid carries SimBench-style profiles (``net.profiles``: a ``load`` table with
``<profile>_pload``/``_qload`` columns and a ``renewables`` table with a ``PV1`` column, three
15-minute steps labelled from 01.01.2016 00:00), the layout :func:`mpvbench.simulate.grids.grid_profiles`
reads: step 0 is night, step 1 gives 0.25 W/Wp, step 2 0.5 W/Wp, so with gamma2 = 2000 Wp and
gamma1 = 800 W every MPV feeds 500 W, then 800 W (clipped).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

pp = pytest.importorskip("pandapower")

from mpvbench.simulate.config import NoiseConfig, QControlConfig, ScenarioConfig  # noqa: E402
from mpvbench.simulate.hosting import first_violation, hosting_capacity  # noqa: E402

N_HOUSES = 10
P_LOAD_W = 100.0  # every house, every step
PV_PER_WP = (0.0, 0.25, 0.5)  # W/Wp at the three steps
START = "2015-12-31T23:00:00Z"  # 01.01.2016 00:00 CET: the first SimBench step
FEEDER = {"r_ohm": 0.67, "x_ohm": 0.30, "max_i_ka": 0.0046}
TRAFO = {"sn_mva": 0.0062, "vk_percent": 1.0, "vkr_percent": 0.5}
SLACK_VM_PU = 1.0705
SERVICE = {"length_km": 0.001, "r_ohm_per_km": 0.1, "x_ohm_per_km": 0.08}
V_LV_KV = 0.4


def feeder_net(*, feeder=FEEDER, trafo=TRAFO, slack_vm_pu=SLACK_VM_PU, p_load_w=P_LOAD_W):
    """The one-feeder grid with SimBench-style profiles (module docstring)."""
    net = pp.create_empty_network(sn_mva=1.0)
    mv = pp.create_bus(net, 20.0, name="MV")
    busbar = pp.create_bus(net, V_LV_KV, name="busbar")
    end = pp.create_bus(net, V_LV_KV, name="F")
    pp.create_ext_grid(net, mv, vm_pu=slack_vm_pu, name="slack")
    pp.create_transformer_from_parameters(
        net, mv, busbar, vn_hv_kv=20.0, vn_lv_kv=V_LV_KV, pfe_kw=0.0, i0_percent=0.0,
        name="trafo", **trafo,
    )  # fmt: skip
    pp.create_line_from_parameters(
        net, busbar, end, length_km=1.0, r_ohm_per_km=feeder["r_ohm"],
        x_ohm_per_km=feeder["x_ohm"], c_nf_per_km=0.0, max_i_ka=feeder["max_i_ka"], name="feeder",
    )  # fmt: skip
    for i in range(N_HOUSES):
        house = pp.create_bus(net, V_LV_KV, name=f"house {i}")
        pp.create_line_from_parameters(
            net, end, house, c_nf_per_km=0.0, max_i_ka=1.0, name=f"service {i}", **SERVICE
        )
        pp.create_load(net, house, p_mw=p_load_w * 1e-6, q_mvar=0.0, name=f"load {i}")
    net.load["profile"] = "H0-A"
    time = ["01.01.2016 00:00", "01.01.2016 00:15", "01.01.2016 00:30"]
    net.profiles = {
        "load": pd.DataFrame({"time": time, "H0-A_pload": 1.0, "H0-A_qload": 0.0}),
        "renewables": pd.DataFrame({"time": time, "PV1": list(PV_PER_WP)}),
        "storage": pd.DataFrame({"time": time}),
        "powerplants": pd.DataFrame({"time": time}),
    }
    return net


def write_grid(net, path) -> str:
    pp.to_json(net, str(path))
    return str(path)


def scenario(grid: str, **changes) -> ScenarioConfig:
    values = {
        "scenario_id": "feeder",
        "grid": grid,
        "start": START,
        "n_steps": 3,
        "beta": 1.0,
        "gamma1_w": 800.0,
        "gamma2_wp": 2000.0,
        "strategy": "none",
        "qcontrol": QControlConfig(mode="none"),
        **changes,
    }
    return ScenarioConfig(**values)


# --- the hand formula --------------------------------------------------------------------------


def receiving_kv(v_send_kv: float, r_ohm: float, x_ohm: float, p_mw: float, q_mvar: float = 0.0):
    """|V| at the end of a series impedance R + jX fed at |V_s|, drawing P + jQ (three-phase, kV,
    ohm, MW): the larger root of V^4 + (2(PR + QX) - Vs^2) V^2 + (P^2 + Q^2)(R^2 + X^2) = 0."""
    b = v_send_kv**2 - 2.0 * (p_mw * r_ohm + q_mvar * x_ohm)
    return math.sqrt(
        b / 2.0 + math.sqrt(b * b / 4.0 - (p_mw**2 + q_mvar**2) * (r_ohm**2 + x_ohm**2))
    )


def series_impedance(feeder=FEEDER, trafo=TRAFO) -> tuple[float, float]:
    """Transformer (referred to 0.4 kV: z = vk/100 * V^2 / S, r = vkr/100 * V^2 / S) plus feeder."""
    z_t = trafo["vk_percent"] / 100 * V_LV_KV**2 / trafo["sn_mva"]
    r_t = trafo["vkr_percent"] / 100 * V_LV_KV**2 / trafo["sn_mva"]
    return r_t + feeder["r_ohm"], math.sqrt(z_t**2 - r_t**2) + feeder["x_ohm"]


def hand_run(mpv_w_each: float, k: int, *, feeder=FEEDER, trafo=TRAFO, slack=SLACK_VM_PU):
    """Voltage at F [pu], feeder and transformer loading [%] with k MPVs feeding mpv_w_each."""
    r, x = series_impedance(feeder, trafo)
    p_mw = (N_HOUSES * P_LOAD_W - k * mpv_w_each) * 1e-6  # consumption at F
    v_kv = receiving_kv(slack * V_LV_KV, r, x, p_mw)
    i_ka = abs(p_mw) / (math.sqrt(3) * v_kv)
    line = i_ka / feeder["max_i_ka"] * 100
    trafo_pct = i_ka * V_LV_KV * math.sqrt(3) / trafo["sn_mva"] * 100
    return v_kv / V_LV_KV, line, trafo_pct


def hand_margins(mpv_w_each: float, k: int, **kw) -> dict[str, float]:
    """How far each criterion is from its limit (negative: compliant) with k MPVs of mpv_w_each;
    the MPVs' strongest step decides (loads are equal at every step)."""
    v0, line0, trafo0 = hand_run(0.0, 0, **kw)
    v, line, trafo = hand_run(mpv_w_each, k, **kw)
    return {
        "en50160": max(v, v0) - 1.10,  # never below 0.90 here
        "vde4105": (v - v0) - 0.03,
        "line": max(line, line0) - 100.0,
        "trafo": max(trafo, trafo0) - 100.0,
    }


def test_hand_formula_against_pandapower():
    """The two-bus formula reproduces pandapower's Newton-Raphson on the feeder to 1e-6 pu:
    the service cables (1e-4 ohm) move a house's voltage by r * P / V^2 < 1e-6 pu."""
    net = feeder_net()
    pp.create_sgens(net, net.load.bus.iloc[:6], p_mw=800e-6)
    pp.runpp(net, tolerance_mva=1e-11)  # the default 1e-8 MVA is 0.01 W: 3e-6 of the flow
    v, line, trafo = hand_run(800.0, 6)
    assert net.res_bus.vm_pu.iloc[2] == pytest.approx(v, abs=1e-6)
    assert net.res_line.loading_percent.iloc[0] == pytest.approx(line, abs=1e-4)
    assert net.res_trafo.loading_percent.iloc[0] == pytest.approx(trafo, abs=1e-4)


#: a hand value must lie this far from its limit for the expected answer to be unambiguous: far
#: above the formula's error (1e-6 pu, 1e-4 %) and the engine's tolerance (1e-10 MVA)
GUARD = {"en50160": 5e-4, "vde4105": 5e-4, "line": 0.5, "trafo": 0.5}


def expected_k(criterion: str, mpv_w_each: float = 800.0) -> int:
    """The largest k whose hand margin is negative for k and every smaller count (k = N if none)."""
    for k in range(1, N_HOUSES + 1):
        margin = hand_margins(mpv_w_each, k)[criterion]
        if margin > 0:
            below = hand_margins(mpv_w_each, k - 1)[criterion]
            assert margin > GUARD[criterion] and below < -GUARD[criterion], (criterion, k)
            return k - 1
    return N_HOUSES


def test_beta_capacity_known_by_construction(tmp_path):
    """beta: every placement finds exactly the hand k for each criterion (VDE 3 % rise against the
    run without MPVs, feeder and transformer loading, EN 50160's 1.10 pu), names the element and
    the step (step 2, the 800 W step), and the reported margins equal the hand values."""
    grid = write_grid(feeder_net(), tmp_path / "feeder.json")
    want = {c: expected_k(c) for c in ("en50160", "vde4105", "line", "trafo")}
    # the construction separates the criteria: line first, then the rise, then voltage/trafo
    assert want == {"en50160": 9, "vde4105": 8, "line": 5, "trafo": 9}
    result = hosting_capacity(scenario=scenario(grid), placements=4, seed=7)
    assert result.n_load_buses == N_HOUSES
    assert list(result.values) == pytest.approx([k / N_HOUSES for k in range(N_HOUSES + 1)])
    for p in result.placements:
        for crit, k in want.items():
            cap = p.criteria[crit]
            assert (cap.status, cap.index, cap.monotone) == ("limited", k, True), crit
            assert cap.capacity == pytest.approx(k / N_HOUSES)
            fv = cap.first_violation
            assert fv.violated and fv.step == 2 and fv.time == "2015-12-31T23:30:00+00:00"
        assert p.criteria["line"].first_violation.name == "feeder"
        assert p.criteria["trafo"].first_violation.name == "trafo"
        assert p.criteria["vde4105"].first_violation.name.startswith("house ")
        assert p.overall.index == 5 and p.overall.binding == ("line",)
        assert len(set(p.mpv_buses)) == N_HOUSES  # a permutation of the houses
        # the margins at the capacity are the hand values
        v0 = hand_run(0.0, 0)[0]
        v8 = hand_run(800.0, want["vde4105"])[0]
        assert p.criteria["vde4105"].at_capacity.value == pytest.approx(v8 - v0, abs=2e-6)
        v9 = hand_run(800.0, want["en50160"])[0]
        assert p.criteria["en50160"].at_capacity.value == pytest.approx(v9, abs=2e-6)
        assert p.criteria["line"].at_capacity.value == pytest.approx(
            hand_run(800.0, 5)[1], abs=1e-3
        )
    # placements differ (each its own seed), the answer does not
    assert len({p.mpv_buses for p in result.placements}) > 1
    summary = result.summary().set_index("criterion")
    assert summary.loc["all", "median"] == pytest.approx(0.5)
    assert summary.loc["line", "binding_element"] == "line feeder (4 of 4)"


def test_gamma1_capacity_known_by_construction(tmp_path):
    """gamma1 at beta = 100 %: every MPV feeds min(0.5 W/Wp * 2000 Wp, gamma1) at step 2, so the
    hand answer is the largest multiple of the 10 W resolution below the continuous crossing of
    each criterion (solved on the hand formula by bisection); crossings beyond 1000 W cannot be
    reached (the modules give no more), and the search reports them as not limited."""
    grid = write_grid(feeder_net(), tmp_path / "feeder.json")
    result = hosting_capacity(scenario=scenario(grid), param="gamma1", placements=2)
    assert result.values[-1] == 2000.0 and result.resolution == 10.0

    def crossing(crit: str) -> float | None:
        f = lambda w: hand_margins(min(w, 1000.0), N_HOUSES)[crit]  # noqa: E731
        if f(1000.0) <= 0:
            return None
        lo, hi = 0.0, 1000.0
        for _ in range(80):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if f(mid) <= 0 else (lo, mid)
        return hi

    checked = 0
    for crit in ("en50160", "vde4105", "line", "trafo"):
        w = crossing(crit)
        for p in result.placements:
            cap = p.criteria[crit]
            if w is None:
                assert cap.status == "not_limited" and cap.capacity == 2000.0
                continue
            # never within a watt of a ladder value, so the expected step is unambiguous
            assert abs(w / 10 - round(w / 10)) * 10 > 1.0, (crit, w)
            assert cap.status == "limited" and cap.monotone
            assert cap.capacity == pytest.approx(math.floor(w / 10) * 10), (crit, w)
            checked += 1
    assert checked >= 3 * len(result.placements)  # the test is not blind


def test_existing_violations(tmp_path):
    """A feeder too weak for its loads: line overloaded without MPVs. "strict" reports it as
    violated without MPVs (with the element); "exclude" leaves the feeder out, so only the
    service cables are checked (1 kA: never reached)."""
    weak = {**FEEDER, "max_i_ka": 0.001}  # 1.4 A drawn by the loads alone
    grid = write_grid(feeder_net(feeder=weak), tmp_path / "weak.json")
    cfg = scenario(grid)
    strict = hosting_capacity(scenario=cfg, placements=1, criteria=["line", "vde4105"])
    cap = strict.placements[0].criteria["line"]
    assert cap.status == "violated_without_mpvs" and cap.first_violation.name == "feeder"
    assert cap.first_violation.step == 0  # night: the loads alone
    assert strict.placements[0].overall.status == "violated_without_mpvs"
    assert strict.placements[0].overall.binding == ("line",)
    loose = hosting_capacity(scenario=cfg, placements=1, criteria=["line"], existing="exclude")
    cap = loose.placements[0].criteria["line"]
    assert cap.excluded == ("feeder",) and cap.status == "not_limited"
    assert cap.at_capacity.name.startswith("service ")


def test_runs_are_the_studys_scenarios(tmp_path):
    """Each run of a search is the scenario a study builds: a gamma run at value v has exactly the
    injections of ScenarioConfig(gamma1=v) with the placement's seed (noise and a battery with a
    generation-dependent strategy included, so the dispatch is re-run); a beta search at n = N and
    n = 0 is the study's beta = 1 and beta = 0. Their power flows agree to the engine tolerance."""
    from mpvbench.simulate.engine import solve_timeseries
    from mpvbench.simulate.hosting import _Placement
    from mpvbench.simulate.scenario import build_scenario

    net = feeder_net()
    pp.create_sgen(net, net.load.bus.iloc[3], p_mw=0.004, sn_mva=0.0045, name="PV", type="PV")
    net.sgen["profile"] = "PV1"
    pp.create_storage(
        net, net.load.bus.iloc[3], p_mw=0.002, max_e_mwh=0.004, sn_mva=0.002,
        min_p_mw=-0.002, max_p_mw=0.002, name="BES",
    )  # fmt: skip
    grid = write_grid(net, tmp_path / "feeder-bes.json")
    cfg = scenario(
        grid,
        beta=0.5,
        strategy="PV-BES-1",
        qcontrol=QControlConfig(mode="qv"),
        noise=NoiseConfig(load_sigma=0.05, pv_sigma=0.05, mpv_sigma=0.05),
        seed=12345,
    )
    run = _Placement(cfg, param="gamma1", criteria=("vde4105",), existing="strict", store=None)
    run.values = np.array([0.0, 300.0, 650.0, 800.0, 2000.0])
    assert run.redispatch
    for i, g1 in enumerate(run.values):
        if g1 == 0:
            continue
        ref = build_scenario(dataclasses_replace(cfg, gamma1_w=float(g1)))
        mine = run.injections(i)
        for name in ("load_p_mw", "load_q_mvar", "sgen_p_mw", "storage_p_mw"):
            assert np.array_equal(getattr(mine, name), getattr(ref.injections, name)), name
        a = solve_timeseries(ref.net, mine, qcontrol=cfg.qcontrol, controlled=ref.controlled)
        b = solve_timeseries(
            ref.net, ref.injections, qcontrol=cfg.qcontrol, controlled=ref.controlled
        )
        assert np.allclose(a.vm_pu, b.vm_pu, atol=1e-12, equal_nan=True)
    # beta: n = N is the study's beta = 1; n = 0 keeps loads, PV, battery of beta = 0
    run = _Placement(cfg, param="beta", criteria=("vde4105",), existing="strict", store=None)
    run.values = np.arange(N_HOUSES + 1) / N_HOUSES
    full = build_scenario(dataclasses_replace(cfg, beta=1.0))
    for name in ("load_p_mw", "load_q_mvar", "sgen_p_mw", "storage_p_mw"):
        assert np.array_equal(
            getattr(run.injections(N_HOUSES), name), getattr(full.injections, name)
        )
    none = build_scenario(dataclasses_replace(cfg, beta=0.0))
    zero = run.injections(0)
    n_sgen = none.injections.sgen_p_mw.shape[1]  # the grid's own sgens come first
    assert np.array_equal(zero.sgen_p_mw[:, :n_sgen], none.injections.sgen_p_mw)
    assert not zero.sgen_p_mw[:, n_sgen:].any()
    assert np.array_equal(zero.storage_p_mw, none.injections.storage_p_mw)
    assert np.array_equal(zero.load_p_mw, none.injections.load_p_mw)
    # n MPVs are the first n buses of the placement's order
    three = run.injections(3).sgen_p_mw[:, n_sgen:]
    on = np.flatnonzero(three.any(axis=0))
    assert sorted(run.scenario.mpv["bus"].to_numpy()[on]) == sorted(run.mpv_buses[:3])


def dataclasses_replace(cfg, **changes):
    import dataclasses

    return dataclasses.replace(cfg, **changes)


# --- the search itself ----------------------------------------------------------------------------


def _counting(pattern):
    calls = []

    def violated(i):
        calls.append(i)
        return pattern(i)

    return violated, calls


def test_first_violation_bisects():
    violated, calls = _counting(lambda i: i >= 37)
    assert first_violation(violated, 100) == (37, True, ())
    assert len(calls) == len(set(calls)) <= math.ceil(math.log2(100)) + 3
    assert first_violation(lambda i: False, 50) == (None, True, ())
    assert first_violation(lambda i: True, 50) == (1, True, ())
    assert first_violation(lambda i: i >= 50, 50) == (50, True, ())


def test_first_violation_neighbour_check_catches_a_dip():
    """Violated at 11, compliant at 12, violated from 13: bisection brackets 12 | 13, the check of
    the bracket's lower neighbour (11) contradicts it, and the scan returns the true first
    violation, 11, flagged."""
    first, monotone, against = first_violation(lambda i: i == 11 or i >= 13, 20)
    assert (first, monotone) == (11, False)
    assert 11 in against and 12 in against


def test_first_violation_uses_and_checks_known_outcomes():
    """Outcomes known from another criterion's search start the bracket and take part in the
    check: index 4 known violated, 5 compliant again -> not monotone, first violation 4."""
    known = {0: False, 4: True, 9: True}
    first, monotone, against = first_violation(lambda i: i == 4 or i >= 9, 20, known=lambda: known)
    assert (first, monotone) == (4, False) and 5 in against
    # the same pattern without the outside knowledge: bisection finds 9, and nothing it
    # evaluates contradicts that (the limitation the docs state)
    assert first_violation(lambda i: i == 4 or i >= 9, 20) == (9, True, ())


def test_bad_options(tmp_path):
    from mpvbench.errors import ConfigError

    grid = write_grid(feeder_net(), tmp_path / "feeder.json")
    cfg = scenario(grid)
    with pytest.raises(ConfigError, match="criteria: unknown 'voltage'"):
        hosting_capacity(scenario=cfg, criteria=["voltage"])
    with pytest.raises(ConfigError, match="--max and --resolution are for gamma1 and gamma2"):
        hosting_capacity(scenario=cfg, max_value=0.5)
    with pytest.raises(ConfigError, match="alpha_target"):
        hosting_capacity(scenario=dataclasses_replace(cfg, alpha_target=0.3))
    with pytest.raises(ConfigError, match="mpvbench conventions"):
        hosting_capacity(scenario=dataclasses_replace(cfg, conventions="pide"))
    with pytest.raises(ConfigError, match="needs MPVs: beta must be > 0"):
        hosting_capacity(scenario=dataclasses_replace(cfg, beta=0.0), param="gamma2")
    with pytest.raises(ConfigError, match="placements"):
        hosting_capacity(scenario=cfg, placements=0)
    with pytest.raises(ConfigError, match="unknown SimBench code"):
        hosting_capacity("1-LV-nowhere--2-sw")


# --- command line --------------------------------------------------------------------------------


def _cli(args):
    from click.testing import CliRunner

    from mpvbench.cli import cli

    return CliRunner().invoke(cli, ["hosting-capacity", *args], catch_exceptions=False)


def test_cli_json_figure_and_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    grid = write_grid(feeder_net(), tmp_path / "feeder.json")
    common = [grid, "--start", START, "--steps", "3", "--qcontrol", "none", "--placements", "2"]
    res = _cli([*common, "--json", "--figure", "hc.png", "--out", "out"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["param"] == "beta" and doc["n_load_buses"] == N_HOUSES
    rows = {r["criterion"]: r for r in doc["summary"]}
    assert rows["line"]["median"] == pytest.approx(0.5) and rows["vde4105"]["median"] == 0.8
    assert doc["results"][0]["all"]["binding"] == ["line"]
    assert "placement 1/2" in res.stderr and "placement 2/2" in res.stderr
    assert (tmp_path / "hc.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in (
        "hosting-capacity.json",
        "hosting-capacity.png",
        "hosting-capacity-placements.csv",
    ):
        assert (tmp_path / "out" / name).is_file()
    table = pd.read_csv(tmp_path / "out" / "hosting-capacity-placements.csv")
    assert set(table.criterion) == {"en50160", "vde4105", "line", "trafo", "all"}
    text = _cli([*common, "--criteria", "vde4105,line"])
    assert text.exit_code == 0
    assert "VDE-AR-N 4105 rise <= 3 %" in text.stdout and "80.0 %" in text.stdout
    assert "line feeder (2 of 2)" in text.stdout and "EN 50160" not in text.stdout


def test_cli_errors(tmp_path):
    grid = write_grid(feeder_net(), tmp_path / "feeder.json")
    res = _cli([grid, "--criteria", "voltage"])
    assert res.exit_code == 2 and "unknown voltage" in res.stderr
    res = _cli([])
    assert res.exit_code == 2 and "give a GRID" in res.stderr
    res = _cli([grid, "--start", START, "--steps", "3", "--max", "3"])
    last = res.stderr.splitlines()[-1]
    assert res.exit_code == 1 and last.startswith("Error: beta is searched over every number")
    res = _cli([grid, "--beta", "1.5", "--param", "gamma1"])
    last = res.stderr.splitlines()[-1]
    assert res.exit_code == 1 and last.startswith("Error: beta: must be in [0, 1], got 1.5")
    res = _cli(["-h"])
    assert "Examples:" in res.stdout and "--placements" in res.stdout

    from click.testing import CliRunner

    from mpvbench.cli import cli

    assert "hosting-capacity" in CliRunner().invoke(cli, ["--help"]).stdout


def test_cli_study_file(tmp_path):
    """--study takes the [base] of a study file (its sweep is not run, and a note says so) and
    the command line replaces its values."""
    grid = write_grid(feeder_net(), tmp_path / "feeder.json")
    study = tmp_path / "study.toml"
    study.write_text(
        f"""name = "hc"
seed = 3

[base]
grid = {json.dumps(grid)}
start = "{START}"
n_steps = 3
strategy = "none"
gamma1_w = 500.0
gamma2_wp = 2000.0

[base.qcontrol]
mode = "none"

[sweep]
beta = [0.0, 1.0]
""",
        encoding="utf-8",
    )
    res = _cli(["--study", str(study), "--placements", "1", "--criteria", "line", "--json"])
    assert res.exit_code == 0, res.output
    assert "the sweep of" in res.stderr and "is not run" in res.stderr
    doc = json.loads(res.stdout)
    assert doc["seed"] == 3 and doc["scenario"]["gamma1_w"] == 500.0
    # 500 W MPVs: the step of 0.25 W/Wp gives 500 W and 0.5 W/Wp is clipped to 500 W
    k = max(k for k in range(N_HOUSES + 1) if hand_margins(500.0, k)["line"] < 0)
    assert doc["summary"][0]["median"] == pytest.approx(k / N_HOUSES)
    res = _cli(["--study", str(study), "--gamma1", "800", "--placements", "1", "--json"])
    doc = json.loads(res.stdout)
    assert doc["scenario"]["gamma1_w"] == 800.0
    assert {r["criterion"]: r["median"] for r in doc["summary"]}["line"] == pytest.approx(0.5)


def test_summary_percentiles_and_bounds():
    """Percentiles are attained capacities (numpy's inverted_cdf), and one that rests on a
    placement without a limit in the range is flagged as a lower bound."""
    from mpvbench.simulate.hosting import (
        CriterionCapacity,
        HostingCapacityResult,
        PlacementCapacity,
    )

    values = np.arange(11) / 10
    placements = []
    for r, k in enumerate([3, 7, 1, 9, 5, 10, 2, 8, 4, 6]):
        status = "not_limited" if k == 10 else "limited"
        cap = CriterionCapacity("line", status, capacity=values[k], index=k)
        overall = CriterionCapacity("all", status, capacity=values[k], index=k)
        placements.append(PlacementCapacity(r + 1, r, (), {"line": cap}, overall, 1, 0.0))
    result = HostingCapacityResult(
        grid="g", param="beta", criteria=("line",), scenario=ScenarioConfig(scenario_id="x"),
        seed=0, existing="strict", values=values, n_load_buses=10, n_mpv=10,
        placements=placements, seconds=0.0,
    )  # fmt: skip
    row = result.summary().set_index("criterion").loc["line"]
    assert (row["p5"], row["median"], row["p95"]) == (0.1, 0.5, 1.0)
    sorted_caps = np.sort([c.capacity for c in result.capacities("line")])
    for q, key in ((5, "p5"), (50, "median"), (95, "p95")):
        assert row[key] == np.percentile(sorted_caps, q, method="inverted_cdf")
    assert not row["p5_lower_bound"] and not row["median_lower_bound"] and row["p95_lower_bound"]
    assert (row["n_limited"], row["n_not_limited"]) == (9, 1)
    share = result.compliant_share()["line"]
    assert share.loc[0.0] == 1.0 and share.loc[0.5] == pytest.approx(0.6)
    assert share.loc[1.0] == pytest.approx(0.1)

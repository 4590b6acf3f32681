"""run_study and the results folder.

The first group runs the study machinery on a stand-in for ``run_scenario`` whose power flows are
plain ``pandapower.runpp`` calls on a SimBench grid (so the writer, the folder contract and the
atomic commit are tested independently of the engine); the second group runs the real pipeline.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import types

import numpy as np
import pandas as pd
import pytest

from mpvbench.errors import ConfigError, PowerFlowNotConverged
from mpvbench.simulate import study as study_mod
from mpvbench.simulate.config import ScenarioConfig, StudyConfig
from mpvbench.simulate.metrics import scenario_metrics
from mpvbench.simulate.study import (
    STEP_TABLES,
    TABLE_SCHEMAS,
    ScenarioOutput,
    open_results,
    run_study,
    step_tables,
    zones_table,
)

GRID = "1-LV-rural1--2-sw"
N_FAKE_STEPS = 4


@functools.lru_cache(maxsize=1)
def _base_net():
    import simbench

    net = simbench.get_simbench_net(GRID)
    profiles = simbench.get_absolute_values(net, profiles_instead_of_study_cases=True)
    net.trafo["tap_changer_type"] = (
        "Ratio"  # SimBench's tap in force (pandapower >= 3 needs the type)
    )
    return net, profiles


def _fake_scenario_and_result(config: ScenarioConfig):
    """A scenario on the SimBench grid with two MPVs, solved step by step with pandapower."""
    import pandapower as pp

    net0, profiles = _base_net()
    net = copy.deepcopy(net0)
    for bus in (3, 7):
        pp.create_sgen(net, bus, p_mw=0.0, sn_mva=config.gamma1_w * 1e-6, type="MPV")
    t0 = 4 * 48  # noon of 3 January, whatever: the steps only need to differ
    steps = range(t0, t0 + N_FAKE_STEPS)
    load_p = profiles[("load", "p_mw")].iloc[list(steps)].to_numpy()
    load_q = profiles[("load", "q_mvar")].iloc[list(steps)].to_numpy()
    pv_p = profiles[("sgen", "p_mw")].iloc[list(steps)].to_numpy()
    mpv_p = np.full((N_FAKE_STEPS, 2), config.beta * config.gamma1_w * 1e-6)
    sgen_p = np.hstack([pv_p, mpv_p])
    storage_p = np.tile(np.array([0.01, -0.005, 0.0, 0.002, -0.001]), (N_FAKE_STEPS, 1))
    sgen_q = np.zeros_like(sgen_p)
    sgen_q[:, 0] = -0.002 * config.beta  # a PV inverter absorbing Q
    storage_q_inj = np.full(storage_p.shape, 0.001)
    out = {k: [] for k in ("vm", "va", "ll", "lpl", "li", "tl", "tpl", "ext_p", "ext_q")}
    for t in range(N_FAKE_STEPS):
        net.load["p_mw"] = load_p[t]
        net.load["q_mvar"] = load_q[t]
        net.sgen["p_mw"] = sgen_p[t]
        net.sgen["q_mvar"] = sgen_q[t]
        net.storage["p_mw"] = storage_p[t]
        net.storage["q_mvar"] = -storage_q_inj[t]
        pp.runpp(net, tolerance_mva=1e-10)
        out["vm"].append(net.res_bus.vm_pu.to_numpy())
        out["va"].append(net.res_bus.va_degree.to_numpy())
        out["ll"].append(net.res_line.loading_percent.to_numpy())
        out["lpl"].append(net.res_line.pl_mw.to_numpy())
        out["li"].append(net.res_line.i_ka.to_numpy())
        out["tl"].append(net.res_trafo.loading_percent.to_numpy())
        out["tpl"].append(net.res_trafo.pl_mw.to_numpy())
        out["ext_p"].append(net.res_ext_grid.p_mw.to_numpy())
        out["ext_q"].append(net.res_ext_grid.q_mvar.to_numpy())
    a = {k: np.array(v) for k, v in out.items()}
    for table in ("load", "sgen", "storage"):
        net[table]["p_mw"] = 0.0
        net[table]["q_mvar"] = 0.0
    injections = types.SimpleNamespace(
        load_p_mw=load_p, load_q_mvar=load_q, sgen_p_mw=sgen_p, storage_p_mw=storage_p
    )
    controlled = types.SimpleNamespace(
        sgen_mask=(net.sgen.type != "MPV").to_numpy(),
        storage_mask=np.ones(len(net.storage), bool),
    )
    e_max = net.storage.max_e_mwh.to_numpy()
    p_cha = np.maximum(storage_p, 0)
    p_dis = np.maximum(-storage_p, 0)
    e = 0.5 * e_max + np.cumsum((0.95 * p_cha - p_dis / 0.95) * 0.25, axis=0)
    bes = types.SimpleNamespace(
        soc=e / e_max, e_mwh=e, p_cha_mw=p_cha, p_dis_mw=p_dis, e_max_mwh=e_max
    )
    zones = pd.Series(np.where(net.bus.index < 2, -1, net.bus.index % 3), index=net.bus.index)
    ts = pd.date_range("2016-01-03 11:00", periods=N_FAKE_STEPS, freq="15min", tz="UTC")
    scenario = types.SimpleNamespace(
        config=config,
        net=net,
        timestamps=ts,
        zones=zones,
        injections=injections,
        controlled=controlled,
        bes=bes,
        alpha=0.1 * config.beta,
    )
    result = types.SimpleNamespace(
        vm_pu=a["vm"],
        va_degree=a["va"],
        line_loading_percent=a["ll"],
        line_pl_mw=a["lpl"],
        line_i_ka=a["li"],
        trafo_loading_percent=a["tl"],
        trafo_pl_mw=a["tpl"],
        sgen_q_mvar=sgen_q,
        storage_q_mvar=storage_q_inj,
        ext_grid_p_mw=a["ext_p"],
        ext_grid_q_mvar=a["ext_q"],
        iterations=np.full(N_FAKE_STEPS, 3),
        engine="runpp",
    )
    return scenario, result


def _fake_run_scenario(config, *, store=None, outputs="all"):
    import pandapower as pp

    if config.beta < 0:  # never: the config forbids it
        raise AssertionError
    if config.gamma2_wp == 999.0:
        raise PowerFlowNotConverged("no", scenario=config.scenario_id, step=2)
    scenario, result = _fake_scenario_and_result(config)
    tables = step_tables(scenario, result) if outputs == "all" else {}
    tables["zones"] = zones_table(scenario)
    return ScenarioOutput(
        config=config,
        alpha=scenario.alpha,
        metrics=scenario_metrics(scenario, result),
        tables=tables,
        grid_json=pp.to_json(scenario.net),
    )


@pytest.fixture
def fake_engine(monkeypatch):
    monkeypatch.setattr(study_mod, "run_scenario", _fake_run_scenario)


def _study(**kw):
    base = ScenarioConfig(scenario_id="base", grid=GRID, n_steps=N_FAKE_STEPS)
    return StudyConfig(name="t", base=base, sweep={"beta": [0.0, 1.0]}, seed=1, **kw)


@pytest.mark.slow
def test_results_folder_contract(fake_engine, tmp_path):
    out = tmp_path / "res"
    result = run_study(_study(), out=out, progress=False)
    assert result.path == out
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        [f"{n}.parquet" for n in TABLE_SCHEMAS]
        + ["scenarios.parquet", "metrics.parquet"]
        + ["study.toml", "run.json", "grids"]
    )
    assert sorted(p.name for p in (out / "grids").iterdir()) == ["s0001.json", "s0002.json"]
    assert not list(tmp_path.glob("res.tmp-*"))
    scen = pd.read_parquet(out / "scenarios.parquet")
    assert list(scen.scenario_id) == ["s0001", "s0002"]
    assert list(scen.beta) == [0.0, 1.0] and {"seed", "alpha", "qcontrol.mode"} <= set(scen)
    assert list(scen["bes.charge_window"].iloc[0]) == [6, 18]
    net, _ = _base_net()
    n_bus, n_line = len(net.bus), len(net.line)
    n_el = len(net.load) + len(net.sgen) + 2 + len(net.storage)
    for name, rows in [
        ("bus", n_bus),
        ("line", n_line),
        ("trafo", len(net.trafo)),
        ("element", n_el),
        ("storage", len(net.storage)),
    ]:
        frame = pd.read_parquet(out / f"{name}.parquet")
        assert len(frame) == 2 * N_FAKE_STEPS * rows, name
        assert list(frame.columns) == TABLE_SCHEMAS[name].names
        assert str(frame.ts.dt.tz) == "UTC"
    zones = pd.read_parquet(out / "zones.parquet")
    assert len(zones) == 2 * n_bus
    element = result.element
    assert set(element.element_type) == {"load", "pv", "mpv", "bes"}
    assert (element.element_type == "mpv").sum() == 2 * 2 * N_FAKE_STEPS
    # the in-memory frames equal the files
    pd.testing.assert_frame_equal(result.metrics, pd.read_parquet(out / "metrics.parquet"))
    again = open_results(out)
    assert again.config == result.config
    pd.testing.assert_frame_equal(again.bus, result.bus)
    assert result.sql("SELECT count(*) AS n FROM metrics").n.iloc[0] == 2


def test_saved_grid_and_element_table_reproduce_the_power_flow(fake_engine, tmp_path):
    """Write a step's element powers back into the saved JSON grid: runpp gives the same vm."""
    import pandapower as pp

    result = run_study(_study(), out=tmp_path / "res", progress=False)
    net = result.grid("s0002")
    step = 2
    el = result.element
    el = el[(el.scenario_id == "s0002") & (el.step == step)]
    for kind, table in (("load", "load"), ("pv", "sgen"), ("mpv", "sgen"), ("bes", "storage")):
        rows = el[el.element_type == kind].set_index("element")
        net[table].loc[rows.index, "p_mw"] = rows.p_mw
        net[table].loc[rows.index, "q_mvar"] = rows.q_mvar
    pp.runpp(net, tolerance_mva=1e-10)
    bus = result.bus[(result.bus.scenario_id == "s0002") & (result.bus.step == step)]
    bus = bus.set_index("bus")
    # same injections, same solver, tolerance 1e-10 MVA: voltages agree far below 1e-9 pu
    np.testing.assert_allclose(net.res_bus.vm_pu.loc[bus.index], bus.vm_pu, atol=1e-9)
    line = result.line[(result.line.scenario_id == "s0002") & (result.line.step == step)]
    line = line.set_index("line")
    np.testing.assert_allclose(
        net.res_line.loading_percent.loc[line.index], line.loading_percent, atol=1e-6
    )


def test_metrics_outputs_skip_step_tables(fake_engine, tmp_path):
    out = tmp_path / "res"
    result = run_study(_study(), out=out, outputs="metrics", progress=False)
    assert not any((out / f"{n}.parquet").exists() for n in STEP_TABLES)
    assert (out / "zones.parquet").exists() and len(result.metrics) == 2
    assert 'outputs = "metrics"' in (out / "study.toml").read_text()
    with pytest.raises(Exception, match="was not written"):
        result.bus  # noqa: B018


def test_in_memory_study(fake_engine):
    result = run_study(_study(), progress=False)
    assert result.path is None
    assert len(result.bus) == 2 * N_FAKE_STEPS * len(_base_net()[0].bus)
    assert list(result.metrics.scenario_id) == ["s0001", "s0002"]


def test_refuses_non_empty_folder_and_overwrites_only_when_asked(fake_engine, tmp_path):
    out = tmp_path / "res"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(ConfigError, match="is not empty"):
        run_study(_study(), out=out, progress=False)
    assert (out / "keep.txt").exists()
    run_study(_study(), out=out, overwrite=True, progress=False)
    assert not (out / "keep.txt").exists() and (out / "metrics.parquet").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_failed_scenario_leaves_nothing_behind(fake_engine, tmp_path):
    out = tmp_path / "res"
    study = StudyConfig(
        name="t",
        base=ScenarioConfig(scenario_id="b", grid=GRID, n_steps=N_FAKE_STEPS),
        sweep={"gamma2_wp": [800.0, 999.0]},
    )
    with pytest.raises(PowerFlowNotConverged):
        run_study(study, out=out, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_unknown_grid_fails_before_running(fake_engine, tmp_path):
    study = StudyConfig(base=ScenarioConfig(scenario_id="b", grid="1-LV-nowhere--0-sw"))
    with pytest.raises(ConfigError, match="unknown SimBench code"):
        run_study(study, out=tmp_path / "r", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_progress_callback_sees_every_scenario(fake_engine):
    seen = []
    run_study(_study(), progress=lambda o: seen.append(o.config.scenario_id))
    assert seen == ["s0001", "s0002"]


def test_bad_workers():
    with pytest.raises(ConfigError, match="workers"):
        run_study(_study(), workers=0)


# --- the real pipeline ---------------------------------------------------------------------------

REAL_DAY = "2016-07-25T00:00:00+02:00"


def _real_study(**kw) -> StudyConfig:
    pytest.importorskip("mpvbench.simulate.engine")
    pytest.importorskip("mpvbench.simulate.scenario")
    base = ScenarioConfig(
        scenario_id="base",
        grid=GRID,
        start=REAL_DAY,
        n_steps=96,
        strategy="PV-BES-2",
        qcontrol={"mode": "qv"},
        bes={"soc_init": "none"},  # drawn from the seed: exercises the seeding
        noise={"load_sigma": 0.05, "pv_sigma": 0.05, "mpv_sigma": 0.05},
    )
    return StudyConfig(name="real", base=base, sweep={"beta": [0.5, 1.0]}, seed=11, **kw)


@pytest.fixture(scope="module")
def real_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("real") / "res"
    return run_study(_real_study(), out=out, progress=False)


@pytest.mark.slow
def test_real_pipeline_tables_have_the_right_shapes(real_results):
    import simbench

    result = real_results
    net = result.grid("s0002")
    base = simbench.get_simbench_net(GRID)
    t = 96
    assert len(result.scenarios) == len(result.metrics) == 2
    # the saved grid holds the SimBench elements plus one PV per BES bus plus the MPVs
    n_mpv = int(result.scenarios.n_mpv.iloc[1])
    assert n_mpv == (net.sgen.type == "MPV").sum() > 0
    assert len(net.sgen) == len(base.sgen) + len(base.storage) + n_mpv
    # saved without SimBench's profile year (11 MB per grid with it)
    assert not net.get("profiles")
    assert (result.path / "grids" / "s0002.json").stat().st_size < 1_000_000
    for name, n in [
        ("bus", len(net.bus)),
        ("line", len(net.line)),
        ("trafo", len(net.trafo)),
        ("storage", len(net.storage)),
        ("element", len(net.load) + len(net.sgen) + len(net.storage)),
    ]:
        frame = result.table(name)
        frame = frame[frame.scenario_id == "s0002"]
        assert len(frame) == t * n, name
        assert sorted(frame.step.unique()) == list(range(t))
    ts = result.bus.ts.drop_duplicates()
    assert ts.iloc[0] == pd.Timestamp(REAL_DAY).tz_convert("UTC") and len(ts) == t
    m = result.metrics.set_index("scenario_id")
    assert (m.n_steps == t).all() and (m.engine == "batched").all()
    # independent checks of two metrics against the per-step tables
    bus = result.bus[result.bus.scenario_id == "s0001"]
    vm = bus.pivot(index="step", columns="bus", values="vm_pu")
    lv = net.bus.index[net.bus.vn_kv < 1.0]  # the voltage metrics cover the LV buses only
    assert len(lv) == len(net.bus) - 1  # all but the MV slack bus
    vm = vm[lv]
    assert m.loc["s0001", "vm_mean_pu"] == pytest.approx(vm.mean(axis=1).mean(), rel=1e-12)
    assert m.loc["s0001", "vm_max_pu"] == vm.max().max()
    line = result.line[result.line.scenario_id == "s0001"]
    trafo = result.trafo[result.trafo.scenario_id == "s0001"]
    assert m.loc["s0001", "gl_mw"] == pytest.approx(line.pl_mw.sum() + trafo.pl_mw.sum(), rel=1e-12)
    ll = line.pivot(index="step", columns="line", values="loading_percent").mean(axis=1).mean()
    assert m.loc["s0001", "ll_mean_percent"] == pytest.approx(ll, rel=1e-12)
    st = result.storage[result.storage.scenario_id == "s0001"]
    assert st.soc.between(0.2 - 1e-9, 0.9 + 1e-9).all()
    # BES throughput from the element table (charging positive) matches the metric
    bes = result.element[
        (result.element.scenario_id == "s0001") & (result.element.element_type == "bes")
    ]
    assert m.loc["s0001", "bes_charged_mwh"] == pytest.approx(
        bes.p_mw.clip(lower=0).sum() * 0.25, rel=1e-9
    )
    # Q(V) is active on this sunny day: PV inverters exchange reactive energy
    assert m.loc["s0002", "q_pv_mvarh"] > 0
    assert result.scenarios.alpha.iloc[1] > result.scenarios.alpha.iloc[0] > 0


@pytest.mark.slow
def test_real_saved_grid_reproduces_vm_in_pandapower(real_results):
    """Re-run sampled steps of the saved grid with pandapower's Newton-Raphson.

    The engine solves to 1e-10 MVA and its Q(V) fixed point is written in the element table; with
    those q fixed, runpp at tolerance 1e-10 MVA must land on the same voltages. 1e-6 pu is the
    issue's agreement bound.
    """
    import pandapower as pp

    result = real_results
    sid = "s0002"
    net0 = result.grid(sid)
    # the saved grid carries SimBench's tap with its type, so pandapower >= 3 applies it too
    assert net0.trafo.tap_pos.tolist() == [1.0]
    assert net0.trafo.tap_changer_type.tolist() == ["Ratio"]
    el_all = result.element[result.element.scenario_id == sid]
    bus_all = result.bus[result.bus.scenario_id == sid]
    sampled = el_all[el_all.step.isin([40, 48, 52])]
    # the sample exercises the reactive power of PV and BES inverters (so the storage sign
    # convention is checked too); MPVs feed active power only
    assert sampled[sampled.element_type == "bes"].q_mvar.abs().max() > 1e-3
    assert sampled[sampled.element_type == "pv"].q_mvar.abs().max() > 1e-3
    assert (el_all[el_all.element_type == "mpv"].q_mvar == 0).all()
    for step in (0, 40, 48, 52, 80):  # night, morning, noon (Q(V) active), evening
        net = copy.deepcopy(net0)
        el = el_all[el_all.step == step]
        for kind, table in (("load", "load"), ("pv", "sgen"), ("mpv", "sgen"), ("bes", "storage")):
            rows = el[el.element_type == kind].set_index("element")
            net[table].loc[rows.index, "p_mw"] = rows.p_mw
            net[table].loc[rows.index, "q_mvar"] = rows.q_mvar
        pp.runpp(net, algorithm="nr", tolerance_mva=1e-10, calculate_voltage_angles=True)
        bus = bus_all[bus_all.step == step].set_index("bus")
        np.testing.assert_allclose(
            net.res_bus.vm_pu.loc[bus.index].to_numpy(), bus.vm_pu.to_numpy(), atol=1e-6, rtol=0
        )


@pytest.mark.slow
def test_real_same_seed_same_files(real_results, tmp_path):
    again = run_study(_real_study(), out=tmp_path / "again", progress=False)
    for name in [*TABLE_SCHEMAS, "scenarios", "metrics"]:
        a = pd.read_parquet(real_results.path / f"{name}.parquet")
        b = pd.read_parquet(again.path / f"{name}.parquet")
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    for name in TABLE_SCHEMAS:  # the streamed tables are even byte-identical
        assert (real_results.path / f"{name}.parquet").read_bytes() == (
            again.path / f"{name}.parquet"
        ).read_bytes(), name
    other = run_study(dataclasses.replace(_real_study(), seed=12), progress=False)
    assert not np.array_equal(other.bus.vm_pu.to_numpy(), real_results.bus.vm_pu.to_numpy())


@pytest.mark.slow
def test_real_workers_equal_serial(tmp_path):
    # short scenarios: the cost here is starting two fresh (spawned) worker processes
    study = _real_study()
    study = dataclasses.replace(study, base=dataclasses.replace(study.base, n_steps=8))
    serial = run_study(study, out=tmp_path / "ser", progress=False)
    parallel = run_study(study, out=tmp_path / "par", workers=2, progress=False)
    for name in [*TABLE_SCHEMAS, "scenarios", "metrics"]:
        a = pd.read_parquet(serial.path / f"{name}.parquet")
        b = pd.read_parquet(parallel.path / f"{name}.parquet")
        pd.testing.assert_frame_equal(a, b, check_exact=True)

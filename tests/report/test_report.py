"""``mpvbench report``: the HTML page of real results folders, checked in headless Chromium.

The results come from real (short) runs of the paper's case studies 2 and 3 and of a small beta x
gamma1 sweep, so every figure of the report is drawn from tables that ``mpvbench simulate``
wrote. The browser test opens the page in Debian's chromium through chromedriver and checks what
a reader would see: no console error, every image decoded (natural width > 0). A guard page with
a broken image proves that the check can fail. The headline's numbers are checked against
independent computations in ``test_headline.py``; here: metrics-only studies, results of older
grid physics, the dead band, the metrics table, axis ranges and the feeder distances.
"""

from __future__ import annotations

import dataclasses
import html
import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from mpvbench.cli import cli
from mpvbench.report import build_report
from mpvbench.simulate.baseline import BASELINE_DIR
from mpvbench.simulate.cases import case_study
from mpvbench.simulate.config import QControlConfig, ScenarioConfig, StudyConfig
from mpvbench.simulate.study import run_study
from tests.report._browser import browser_missing_reason, load_page

#: 08:00-14:00 local time of the case day: sun, BES charging, Q control at work
DAY_START = "2016-07-25T08:00:00+02:00"
N_STEPS = 24


def _short(study: StudyConfig) -> StudyConfig:
    base = dataclasses.replace(study.base, start=DAY_START, n_steps=N_STEPS)
    return dataclasses.replace(study, base=base)


@pytest.fixture(scope="module")
def case2_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("case2") / "results"
    run_study(_short(case_study(2)), out=out, progress=False)
    return out


@pytest.fixture(scope="module")
def case3_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("case3") / "results"
    run_study(_short(case_study(3)), out=out, progress=False)
    return out


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    study = case_study(1)
    study = dataclasses.replace(
        study,
        base=dataclasses.replace(study.base, start=DAY_START, n_steps=8),
        sweep={"beta": [0.0, 1.0], "gamma1_w": [600.0, 800.0], "gamma2_wp": [2000.0]},
    )
    out = tmp_path_factory.mktemp("sweep") / "results"
    run_study(study, out=out, progress=False)
    return out


def _images(page: str) -> list[str]:
    return re.findall(r'<img src="data:image/png;base64,[^"]+" alt="([^"]*)">', page)


def test_case2_report_has_fig5_and_heatmaps(case2_dir):
    path = build_report(case2_dir)
    assert path == case2_dir / "report.html"
    page = path.read_text(encoding="utf-8")
    assert "paper Fig. 5" in page and "paper Fig. 6" not in page and "paper Fig. 4" not in page
    alts = _images(page)
    assert "mean voltage and DER reactive power per Q mode" in alts
    assert sum(a.startswith("voltage heat map of") for a in alts) == 4
    assert sum(a.startswith("MPV voltage rise heat map of") for a in alts) == 4
    assert sum(a.startswith("voltage profile along the feeders of") for a in alts) == 4
    for mode in ("qv", "cosphi_p", "fixed_cosphi", "none"):
        assert f"qcontrol.mode={mode}" in page
    assert "<script" not in page and "http" not in page.split("<body>")[1]


def test_case3_report_has_fig6(case3_dir, tmp_path):
    path = build_report(case3_dir, tmp_path / "sub" / "r.html", max_heatmaps=1)
    page = path.read_text(encoding="utf-8")
    assert "paper Fig. 6" in page
    alts = _images(page)
    assert "BES power, SoC and line loading per strategy" in alts
    assert sum(a.startswith("voltage heat map of") for a in alts) == 1
    assert sum(a.startswith("voltage profile along the feeders of") for a in alts) == 1
    assert "Figures of the first 1 of 3 scenarios" in page


def test_sweep_report_has_fig4_and_no_heatmaps(sweep_dir):
    page = build_report(sweep_dir).read_text(encoding="utf-8")
    assert "paper Fig. 4" in page
    assert "paper metrics against beta" in _images(page)
    assert 'outputs = "metrics"' in page
    assert not any(a.startswith("voltage heat map") for a in _images(page))


def test_data_source_counts(case2_dir):
    page = build_report(case2_dir).read_text(encoding="utf-8")
    assert re.search(r"<th>simbench</th><td>4</td>", page)


def test_cli_prints_the_path(case2_dir, tmp_path):
    out = tmp_path / "x.html"
    res = CliRunner().invoke(cli, ["report", str(case2_dir), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert res.output.strip() == str(out)
    assert out.is_file()


def test_cli_help_and_errors(tmp_path):
    runner = CliRunner()
    res = runner.invoke(cli, ["report", "-h"])
    assert res.exit_code == 0 and "mpvbench report results/case2" in res.output
    res = runner.invoke(cli, ["report", str(tmp_path / "nothing")])
    assert res.exit_code == 1
    assert res.output.strip() == f"Error: results folder not found: {tmp_path / 'nothing'}"
    (tmp_path / "empty").mkdir()
    res = runner.invoke(cli, ["report", str(tmp_path / "empty")])
    assert res.exit_code == 1
    assert res.output.strip().startswith("Error: ") and "study.toml is missing" in res.output
    assert "Traceback" not in res.output


_NO_BROWSER = browser_missing_reason()


@pytest.mark.skipif(_NO_BROWSER is not None, reason=f"headless browser test: {_NO_BROWSER}")
def test_report_in_headless_chromium(case2_dir, case3_dir, sweep_dir, tmp_path):
    for folder in (case2_dir, case3_dir, sweep_dir):
        path = build_report(folder)
        seen = load_page(path)
        assert seen["errors"] == [], seen["errors"]
        assert seen["images"], "the page shows no image"
        blank = [(alt, w) for alt, w, complete in seen["images"] if not (complete and w > 0)]
        assert blank == [], f"images not displayed: {blank}"
        assert seen["title"].endswith("mpvbench report")


@pytest.mark.skipif(_NO_BROWSER is not None, reason=f"headless browser test: {_NO_BROWSER}")
def test_browser_check_sees_a_broken_image(tmp_path):
    """Guard: the same check reports a broken image and its console error."""
    page = tmp_path / "broken.html"
    page.write_text(
        '<!DOCTYPE html><html><head><title>t</title><link rel="icon" href="data:,"></head>'
        '<body><img src="missing.png" alt="gone"></body></html>',
        encoding="utf-8",
    )
    seen = load_page(page)
    assert [(a, w) for a, w, _ in seen["images"]] == [("gone", 0)]
    assert any("missing.png" in e for e in seen["errors"]), seen["errors"]


def _cells(page: str) -> dict[str, dict[str, tuple[str, str]]]:
    """Headline cells: scenario -> criterion -> (verdict, text without tags)."""
    out: dict[str, dict[str, tuple[str, str]]] = {}
    for sid, row in re.findall(r'<tr data-scenario="([^"]+)">(.*?)</tr>', page, flags=re.S):
        for key, verdict, body in re.findall(
            r'<td class="[a-z]+" data-criterion="([a-z0-9_]+)" data-verdict="([a-z]+)"[^>]*>'
            r"(.*?)</td>",
            row,
            flags=re.S,
        ):
            out.setdefault(sid, {})[key] = (verdict, re.sub(r"<[^>]+>", " ", body))
    return out


def test_metrics_only_study_gets_its_headline_from_the_metrics(sweep_dir):
    """beta in {0, 1} x gamma1: the beta = 0 scenarios are the baseline; nothing is located."""
    page = html.unescape(build_report(sweep_dir).read_text(encoding="utf-8"))
    assert not (sweep_dir / BASELINE_DIR).exists(), "the study's own beta = 0 runs suffice"
    assert "compared with the study's own scenarios without MPVs" in page
    scenarios = pd.read_parquet(sweep_dir / "scenarios.parquet")
    metrics = pd.read_parquet(sweep_dir / "metrics.parquet").set_index("scenario_id")
    cells = _cells(page)
    assert set(cells) == set(scenarios["scenario_id"])
    base_min = metrics.loc[scenarios.loc[scenarios["beta"] == 0, "scenario_id"], "vm_min_pu"]
    for _, sc in scenarios.iterrows():
        sid, m = sc["scenario_id"], metrics.loc[sc["scenario_id"]]
        row = cells[sid]
        over = m["vm_max_pu"] > 1.10 or m["vm_min_pu"] < 0.90
        assert row["en50160"][0] == ("fail" if over else "pass")
        assert row["trafo"][0] == ("fail" if m["trafo_loading_max_percent"] > 100 else "pass")
        assert row["reverse_flow"][0] == ("fail" if m["reverse_flow_hours"] > 0 else "pass")
        assert "not located: no per-step tables" in row["line"][1]
        if sc["beta"] == 0:
            assert row["vde4105"][0] == "pass" and "no MPVs" in row["vde4105"][1]
        else:
            bound = m["vm_max_pu"] - base_min.min()
            assert row["vde4105"][0] == ("pass" if bound <= 0.03 else "unknown")
            assert f"at most {100 * bound:.2f} %" in row["vde4105"][1]
    assert "No feeder profiles" in page


def test_metrics_only_study_without_beta0_gets_a_computed_baseline(tmp_path):
    study = StudyConfig(
        name="mo",
        base=ScenarioConfig(scenario_id="b", start=DAY_START, n_steps=4, beta=1.0),
        outputs="metrics",
    )
    out = tmp_path / "results"
    run_study(study, out=out, progress=False)
    res = CliRunner().invoke(cli, ["report", str(out)])
    assert res.exit_code == 0, res.output
    assert f"Note: computing the beta = 0 baseline of 1 scenarios into {out / BASELINE_DIR}" in (
        res.output
    )
    assert (out / BASELINE_DIR / "metrics.parquet").is_file()
    assert not (out / BASELINE_DIR / "bus.parquet").exists()  # metrics only, like the study
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "computed by this report, 1 scenario" in page
    res = CliRunner().invoke(cli, ["report", str(out)])
    assert "Note: computing" not in res.output, "the second report computes nothing"


def test_results_of_older_grid_physics_get_no_baseline(case2_dir, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(case2_dir, old, ignore=shutil.ignore_patterns(BASELINE_DIR))
    identity = json.loads((old / "run.json").read_text(encoding="utf-8"))
    identity.pop("grid_model")
    (old / "run.json").write_text(json.dumps(identity), encoding="utf-8")
    res = CliRunner().invoke(cli, ["report", str(old)])
    assert res.exit_code == 0, res.output
    assert "Warning: " in res.output and "other grid physics" in res.output
    assert not (old / BASELINE_DIR).exists()
    page = html.unescape((old / "report.html").read_text(encoding="utf-8"))
    assert "No β = 0 baseline" in page and "before transformer taps were in force" in page
    for row in _cells(page).values():
        assert row["vde4105"][0] == "unknown" and row["losses"][0] == "unknown"


@pytest.fixture(scope="module")
def winter_dir(tmp_path_factory):
    """Q(V) on a January morning: hardly any PV, voltages inside the dead band."""
    study = StudyConfig(
        name="winter",
        base=ScenarioConfig(
            scenario_id="b",
            start="2016-01-12T07:00:00+01:00",
            n_steps=8,
            beta=1.0,
            qcontrol=QControlConfig(mode="qv"),
        ),
    )
    out = tmp_path_factory.mktemp("winter") / "results"
    run_study(study, out=out, progress=False)
    return out


@pytest.mark.parametrize("which", ["winter", "case2"])
def test_dead_band_is_said_exactly_where_q_is_zero(which, winter_dir, case2_dir):
    folder = winter_dir if which == "winter" else case2_dir
    page = html.unescape(build_report(folder, baseline="none").read_text(encoding="utf-8"))
    assert "No β = 0 baseline (--baseline none)" in page
    element = pd.read_parquet(folder / "element.parquet")
    scenarios = pd.read_parquet(folder / "scenarios.parquet").set_index("scenario_id")
    der = element[element["element_type"].isin(["pv", "bes"])]
    q_step = der.groupby(["scenario_id", "step"])["q_mvar"].apply(lambda q: np.abs(q).sum())
    said = dict(re.findall(r'<tr data-scenario="([^"]+)">(.*?)</tr>', page, flags=re.S))
    qv_zero = []
    for sid, row in said.items():
        zero = bool((q_step.loc[sid] == 0.0).all())
        is_qv = scenarios.loc[sid, "qcontrol.mode"] == "qv"
        states = "at any of the" in row and "inside the dead band" in row
        assert states == (zero and is_qv), (sid, zero, is_qv)
        qv_zero.append(zero and is_qv)
    if which == "winter":
        assert any(qv_zero), "guard: the winter morning must stay inside the dead band"


def test_metrics_table_labels_and_no_empty_columns(case2_dir):
    page = build_report(case2_dir, baseline="existing").read_text(encoding="utf-8")
    table = re.search(r'<table class="metrics">(.*?)</table>', page, flags=re.S).group(1)
    heads = re.findall(r'<th title="([^"]+)">', table)
    rows = re.findall(r"<tr>((?:<td>.*?</td>)+)</tr>", table)
    values = [re.findall(r"<td>(.*?)</td>", r) for r in rows]
    assert len(values) == 4 and all(len(v) == len(heads) for v in values)
    for i, col in enumerate(heads):
        assert any(v[i] for v in values), f"column {col} has no value"
    assert "alpha_pide" not in heads and "pv_penetration_pide" not in heads
    assert "Left out, without a value in any scenario: alpha_pide, pv_penetration_pide" in page
    assert "VM: mean bus voltage<br>" in table and "[pu]" in table
    assert "white-space: normal" in page  # headers wrap instead of being cut off


def test_voltage_axes_have_a_minimum_span():
    """A change of 0.0005 pu is drawn within at least 0.02 pu, not as a cliff."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpvbench.report import figures

    fig, ax = plt.subplots()
    figures._voltage_ylim(ax, np.array([1.0000, 1.0005]))
    lo, hi = ax.get_ylim()
    plt.close(fig)
    assert hi - lo == pytest.approx(figures.MIN_VM_SPAN_PU)
    assert lo < 1.0 and hi > 1.0005
    assert figures._span(0.99, 1.06, 0.02) == (0.99, 1.06)  # a wide range is kept


def test_feeder_distances_by_hand():
    """Bus 5 of the paper's grid: busbar 4 -> 7 -> 12 -> 14 -> 6 -> 5, the lines' lengths summed."""
    from mpvbench.report._headline import grid_info
    from mpvbench.simulate.grids import load_grid
    from mpvbench.simulate.zones import feeder_zones

    net = load_grid("1-LV-rural1--2-sw")
    info = grid_info(net)
    path = [4, 7, 12, 14, 6, 5]
    by_pair = {frozenset((int(a), int(b))): float(km) for a, b, km in
               net.line[["from_bus", "to_bus", "length_km"]].itertuples(index=False)}  # fmt: skip
    expected = sum(by_pair[frozenset(p)] for p in zip(path, path[1:]))
    assert info.distance_km[5] == pytest.approx(expected, abs=1e-12)
    assert info.distance_km[4] == 0.0 and 0 not in info.distance_km.index  # MV bus left out
    zones = feeder_zones(net)
    assert (info.feeder == zones.reindex(info.feeder.index)).all()
    for u, v in info.edges:  # every edge points away from the transformer
        assert info.distance_km[u] <= info.distance_km[v]
    assert info.n_bes == len(net.storage) and info.bes_kwh == pytest.approx(
        net.storage.max_e_mwh.sum() * 1e3
    )


def test_cli_baseline_option(case3_dir, tmp_path):
    res = CliRunner().invoke(cli, ["report", "-h"])
    assert "--baseline [auto|existing|none]" in res.output and "--max-figures" in res.output
    out = tmp_path / "r.html"
    res = CliRunner().invoke(
        cli, ["report", str(case3_dir), "--baseline", "none", "--max-heatmaps", "0", "--out", out]
    )
    assert res.exit_code == 0, res.output
    assert res.output.strip() == str(out)
    assert "--baseline none" in out.read_text(encoding="utf-8")

"""The report's headline: pass/fail per criterion against independent computations.

The study is built so that its two scenarios pass and fail different criteria: the paper's grid
(configuration 1, with batteries) at the neutral transformer tap (2.5 % above SimBench's own
position), a summer midday, an MPV at every load bus behind 60 kWp of modules, with
microinverters of 800 W (a plausible balcony) or 20 kW (far beyond one: it drives the rise past
3 % and the voltage past 1.10 pu). The report computes the beta = 0 baseline itself.

Every number of the page is checked against a computation that shares nothing with the
report's code: the per-step Parquet tables read with DuckDB, a beta = 0 witness run here as its
own study (same study seed, so the same scenario seed: asserted), and the transformer's reverse
flow from pandapower's Newton-Raphson (``pandapower.runpp`` of every step on the saved grid with
the step's powers from ``element.parquet``).

Tolerances: values read from the same Parquet floats are compared at 1e-9 (the page carries
each value's full ``repr`` in ``data-value``; sums may differ in their order of addition); the rise against the witness at 1e-9 pu (same seed and code
path, deterministic: in practice identical); pandapower's reverse flow at 1e-6 MWh (its
Newton-Raphson stops at 1e-8 MVA mismatch per bus, 16 steps of 0.25 h: < 1e-7 MWh).
"""

from __future__ import annotations

import dataclasses
import re
from html.parser import HTMLParser

import duckdb
import numpy as np
import pandas as pd
import pytest

from mpvbench.report import build_report
from mpvbench.report._headline import CRITERIA
from mpvbench.simulate.baseline import BASELINE_DIR, ensure_baseline
from mpvbench.simulate.config import QControlConfig, ScenarioConfig, StudyConfig
from mpvbench.simulate.study import run_study
from tests.report._browser import browser_missing_reason, load_page

LOCAL_TZ = "Europe/Berlin"
PLANNER = StudyConfig(
    name="planner",
    seed=3,
    base=ScenarioConfig(
        scenario_id="base",
        grid="1-LV-rural1--1-sw",
        trafo_tap_pos=0,
        start="2016-07-25T10:00:00+02:00",
        n_steps=16,
        beta=1.0,
        gamma1_w=800.0,
        gamma2_wp=60000.0,
        strategy="PV-BES-1",
        qcontrol=QControlConfig(mode="none"),
    ),
    sweep={"gamma1_w": [800.0, 20000.0]},
)


@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    """(results folder, witness folder): the study, and its beta = 0 twin run as a study."""
    root = tmp_path_factory.mktemp("planner")
    out = root / "results"
    run_study(PLANNER, out=out, progress=False)
    witness = dataclasses.replace(
        PLANNER, sweep={}, base=dataclasses.replace(PLANNER.base, beta=0.0)
    )
    run_study(witness, out=root / "witness", progress=False)
    build_report(out)
    return out, root / "witness"


class _Headline(HTMLParser):
    """The headline table: per scenario row, each criterion cell's attributes and text."""

    def __init__(self):
        super().__init__()
        self.rows: dict[str, dict[str, dict]] = {}
        self.header: list[str] = []
        self._in = False
        self._row = None
        self._cell = None
        self._th = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table" and a.get("class") == "headline":
            self._in = True
        if not self._in:
            return
        if tag == "tr" and "data-scenario" in a:
            self._row = self.rows.setdefault(a["data-scenario"], {})
        elif tag == "td" and self._row is not None and "data-criterion" in a:
            self._cell = {**a, "text": ""}
            self._row[a["data-criterion"]] = self._cell
        elif tag == "th":
            self._th = ""

    def handle_endtag(self, tag):
        if tag == "table" and self._in:
            self._in = False
        elif tag == "td":
            self._cell = None
        elif tag == "th" and self._th is not None:
            self.header.append(self._th)
            self._th = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell["text"] += data
        if self._th is not None:
            self._th += data


def _page(folder) -> _Headline:
    parser = _Headline()
    parser.feed((folder / "report.html").read_text(encoding="utf-8"))
    return parser


def _local(ts) -> str:
    """A UTC stamp (DuckDB hands back naive UTC under ``TimeZone = 'UTC'``) as local time."""
    t = pd.Timestamp(ts)
    t = t.tz_localize("UTC") if t.tzinfo is None else t
    return t.tz_convert(LOCAL_TZ).strftime("%Y-%m-%d %H:%M %Z")


def _lv_buses(folder, sid) -> list[int]:
    """LV buses (below 1 kV) of the saved grid."""
    import pandapower as pp

    net = pp.from_json(str(folder / "grids" / f"{sid}.json"))
    return [int(b) for b in net.bus.index[net.bus.vn_kv < 1.0]]


def _exchange_by_runpp(folder, sid) -> pd.Series:
    """Power drawn from the MV grid at each step [MW], by pandapower's Newton-Raphson."""
    import pandapower as pp

    net = pp.from_json(str(folder / "grids" / f"{sid}.json"))
    element = pd.read_parquet(folder / "element.parquet", filters=[("scenario_id", "==", sid)])
    tables = {"load": net.load, "pv": net.sgen, "mpv": net.sgen, "bes": net.storage}
    out = {}
    for step, rows in element.groupby("step"):
        for kind, table in tables.items():
            part = rows[rows["element_type"] == kind]
            table.loc[part["element"].to_numpy(), "p_mw"] = part["p_mw"].to_numpy()
            table.loc[part["element"].to_numpy(), "q_mvar"] = part["q_mvar"].to_numpy()
        pp.runpp(net, init="dc", tolerance_mva=1e-9)
        out[int(step)] = float(net.res_ext_grid.p_mw.sum())
    return pd.Series(out).sort_index()


def _reference(out, witness) -> dict[str, dict[str, dict]]:
    """Every criterion of every scenario, computed here from the tables (module docstring)."""
    con = duckdb.connect()
    con.execute("SET TimeZone = 'UTC'")
    scenarios = pd.read_parquet(out / "scenarios.parquet")
    wit = pd.read_parquet(witness / "scenarios.parquet")
    assert set(scenarios["seed"]) == set(wit["seed"]), "the witness must share the seed"
    assert int(wit["n_mpv"].iloc[0]) == 0
    wid = str(wit["scenario_id"].iloc[0])
    ref = {}

    def q(sql: str) -> pd.DataFrame:
        return con.execute(sql).df()

    for sid in scenarios["scenario_id"]:
        lv = _lv_buses(out, sid)
        bus = f"read_parquet('{out / 'bus.parquet'}')"
        wbus = f"read_parquet('{witness / 'bus.parquet'}')"
        lv_list = ",".join(map(str, lv))
        vm = q(
            f"SELECT step, ts, bus, vm_pu FROM {bus} WHERE scenario_id = '{sid}' "
            f"AND bus IN ({lv_list}) ORDER BY vm_pu DESC"
        )
        rise = q(
            f"SELECT a.step, a.ts, a.bus, a.vm_pu - b.vm_pu AS rise FROM {bus} a JOIN {wbus} b "
            f"ON a.step = b.step AND a.bus = b.bus WHERE a.scenario_id = '{sid}' "
            f"AND b.scenario_id = '{wid}' AND a.bus IN ({lv_list}) ORDER BY rise DESC"
        )
        r = {}
        vmax, vmin = float(vm["vm_pu"].max()), float(vm["vm_pu"].min())
        r["en50160"] = {
            "value": vmax,
            "verdict": "fail" if vmax > 1.10 or vmin < 0.90 else "pass",
            "bus": int(vm["bus"].iloc[0]),
            "ts": vm["ts"].iloc[0],
        }
        r["vde4105"] = {
            "value": float(rise["rise"].iloc[0]),
            "verdict": "fail" if rise["rise"].iloc[0] > 0.03 else "pass",
            "bus": int(rise["bus"].iloc[0]),
            "ts": rise["ts"].iloc[0],
        }
        for kind in ("line", "trafo"):
            t = q(
                f"SELECT step, ts, {kind} AS element, loading_percent FROM "
                f"read_parquet('{out / (kind + '.parquet')}') WHERE scenario_id = '{sid}' "
                "ORDER BY loading_percent DESC"
            )
            peak = float(t["loading_percent"].iloc[0])
            r[kind] = {
                "value": peak,
                "mean": float(t["loading_percent"].mean()),
                "verdict": "fail" if peak > 100.0 else "pass",
                "element": int(t["element"].iloc[0]),
                "ts": t["ts"].iloc[0],
            }
        p = _exchange_by_runpp(out, sid)
        reverse = -p[p < 0]
        ts_of = vm.groupby("step")["ts"].first()
        r["reverse_flow"] = {
            "value": float(reverse.sum() * 0.25),
            "hours": float(len(reverse) * 0.25),
            "verdict": "fail" if len(reverse) else "pass",
            "ts": ts_of[int(p.idxmin())] if len(reverse) else None,
            "gap_mw": float(np.diff(np.sort(p.to_numpy())[:2])[0]),
        }

        def losses_mwh(folder, scenario):
            return float(
                q(
                    "SELECT sum(pl_mw) * 0.25 AS e FROM (SELECT pl_mw FROM "
                    f"read_parquet('{folder / 'line.parquet'}') WHERE scenario_id = '{scenario}' "
                    "UNION ALL SELECT pl_mw FROM "
                    f"read_parquet('{folder / 'trafo.parquet'}') WHERE scenario_id = '{scenario}')"
                )["e"].iloc[0]
            )

        gl, gl0 = losses_mwh(out, sid), losses_mwh(witness, wid)
        r["losses"] = {"value": gl, "verdict": "fail" if gl > gl0 else "pass"}
        ref[str(sid)] = r
    return ref


def test_headline_against_independent_computation(planner):
    out, witness = planner
    ref = _reference(out, witness)
    page = _page(out)
    assert set(page.rows) == set(ref)
    verdicts = set()
    for sid, expected in ref.items():
        cells = page.rows[sid]
        assert set(cells) == {c.key for c in CRITERIA}
        for key, want in expected.items():
            cell = cells[key]
            verdicts.add(want["verdict"])
            assert cell["data-verdict"] == want["verdict"], (sid, key, cell["text"])
            assert cell["text"].startswith(want["verdict"].upper()), cell["text"]
            tol = 1e-6 if key == "reverse_flow" else 1e-9
            assert float(cell["data-value"]) == pytest.approx(want["value"], abs=tol), (sid, key)
            if want.get("ts") is not None:
                if key != "reverse_flow" or want["gap_mw"] > 1e-6:
                    assert _local(want["ts"]) in cell["text"], (sid, key, cell["text"])
            if "bus" in want:
                assert f"(bus {want['bus']}," in cell["text"], (sid, key, cell["text"])
            if key in ("line", "trafo"):
                assert f"({key} {want['element']})" in cell["text"]
                assert f"mean {want['mean']:.1f} %" in cell["text"]
            if key == "reverse_flow":
                assert cell["text"].split("FAIL ")[-1].startswith(f"{want['hours']:g} h")
    # guard: the study exercises both verdicts (else the comparison above could be blind)
    assert verdicts == {"pass", "fail"}
    assert ref["s0001"]["vde4105"]["verdict"] == "pass"
    assert ref["s0002"]["vde4105"]["verdict"] == "fail"
    assert ref["s0002"]["en50160"]["verdict"] == "fail"


def test_headline_states_mpvs_batteries_and_baseline(planner):
    out, _ = planner
    import pandapower as pp

    text = (out / "report.html").read_text(encoding="utf-8")
    net = pp.from_json(str(out / "grids" / "s0001.json"))
    n_bes = len(net.storage)
    kwh = float(net.storage.max_e_mwh.sum()) * 1e3
    kw = float(net.storage.min_p_mw.abs().sum()) * 1e3
    n_mpv = int((net.sgen.type == "MPV").sum())
    assert n_bes > 0 and n_mpv > 0
    assert re.search(rf'data-bes="{n_bes}" data-kwh="{kwh:.6g}"', text)
    assert f"<b>{n_bes} units: {kwh:.1f} kWh, {kw:.1f} kW</b>" in text
    assert f"{n_mpv} × 60.00 kWp = {n_mpv * 60:.1f} kWp" in text
    # the baseline: computed by the report, into the labelled sub-folder, and said so
    assert (out / BASELINE_DIR / "metrics.parquet").is_file()
    assert "β = 0 baseline" in text and f"{BASELINE_DIR}/" in text
    base = pd.read_parquet(out / BASELINE_DIR / "scenarios.parquet")
    # gamma1 only shapes the MPVs: one baseline serves both scenarios, with their seed
    assert len(base) == 1 and int(base["n_mpv"].iloc[0]) == 0
    assert base["seed"].iloc[0] == pd.read_parquet(out / "scenarios.parquet")["seed"].iloc[0]
    assert "Europe/Berlin (CEST)" in text


def test_second_report_reuses_the_baseline(planner):
    out, _ = planner
    stamp = (out / BASELINE_DIR / "metrics.parquet").stat().st_mtime_ns
    build_report(out)
    assert (out / BASELINE_DIR / "metrics.parquet").stat().st_mtime_ns == stamp
    assert ensure_baseline(out).n_computed == 0
    assert "computed by an earlier report and reused" in (out / "report.html").read_text("utf-8")


def test_feeder_profile_figure_written(planner, tmp_path):
    """The feeder profile of each scenario is on the page; written out here to be looked at."""
    import base64
    import io

    from PIL import Image

    out, _ = planner
    text = (out / "report.html").read_text(encoding="utf-8")
    found = re.findall(r'<img src="data:image/png;base64,([^"]+)" alt="voltage profile along the '
                       r'feeders of (s\d+)', text)  # fmt: skip
    assert [sid for _, sid in found] == ["s0001", "s0002"]
    for data, sid in found:
        png = base64.b64decode(data)
        (tmp_path / f"feeder-profile-{sid}.png").write_bytes(png)
        image = Image.open(io.BytesIO(png))
        assert image.width > 600 and image.height > 400
    assert (tmp_path / "feeder-profile-s0002.png").stat().st_size > 10_000


def test_headline_table_api_matches_the_page(planner):
    from mpvbench.report._headline import headline

    out, _ = planner
    table = headline(out, baseline="existing")
    page = _page(out)
    for _, row in table.iterrows():
        cell = page.rows[row["scenario_id"]][row["criterion"]]
        assert cell["data-verdict"] == row["verdict"]


_NO_BROWSER = browser_missing_reason()

_EXTRACT = """
const t = document.querySelector('table.headline');
if (!t) { return null; }
const r = t.getBoundingClientRect();
const heads = Array.from(t.querySelectorAll('th.criterion')).map(th => [th.dataset.criterion,
  th.innerText]);
const rows = Array.from(t.querySelectorAll('tr[data-scenario]')).map(tr => [tr.dataset.scenario,
  Array.from(tr.querySelectorAll('td[data-criterion]')).map(td => [td.dataset.criterion,
    td.dataset.verdict, td.querySelector('.verdict').innerText,
    getComputedStyle(td.querySelector('.verdict')).backgroundColor])]);
return {top: r.top, bottom: r.bottom, heads: heads, rows: rows};
"""


@pytest.mark.skipif(_NO_BROWSER is not None, reason=f"headless browser test: {_NO_BROWSER}")
def test_first_screen_in_headless_chromium(planner, tmp_path):
    """The first screen (1366 x 768) shows the whole headline table with every criterion."""
    from PIL import Image

    out, witness = planner
    shot = tmp_path / "first-screen.png"
    seen = load_page(out / "report.html", screenshot=shot, script=_EXTRACT)
    assert seen["errors"] == [], seen["errors"]
    blank = [(alt, w) for alt, w, complete in seen["images"] if not (complete and w > 0)]
    assert seen["images"] and blank == [], blank
    head = seen["result"]
    assert head is not None, "no headline table on the page"
    width, height = seen["viewport"]
    assert 0 <= head["top"] and head["bottom"] <= height, (head["top"], head["bottom"], height)
    titles = dict(head["heads"])
    for key, words in (
        ("en50160", "EN 50160"),
        ("vde4105", "VDE-AR-N 4105"),
        ("line", "Line loading"),
        ("trafo", "Transformer loading"),
        ("reverse_flow", "Reverse flow"),
        ("losses", "Losses"),
    ):
        assert words in titles[key], titles
    ref = _reference(out, witness)
    colours = {}
    for sid, cells in head["rows"]:
        assert [c[0] for c in cells] == [c.key for c in CRITERIA]
        for key, verdict, badge, colour in cells:
            assert verdict == ref[sid][key]["verdict"], (sid, key)
            assert badge == verdict.upper()
            colours[verdict] = colour
    assert colours["pass"] != colours["fail"]
    image = Image.open(shot).convert("RGB")
    assert image.size == (width, height)
    pixels = np.asarray(image).reshape(-1, 3)
    for rgb in ((198, 40, 40), (46, 125, 50)):  # the FAIL and PASS badges (#c62828, #2e7d32)
        assert (pixels == rgb).all(axis=1).any(), f"no pixel of {rgb} on the first screen"

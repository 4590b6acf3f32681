"""``mpvbench report RESULTS_DIR --compare OTHER``: a study and its re-run side by side.

The demo study (cut short) runs on one sample store and is re-run with ``mpvbench simulate
--rerun`` on a second store of another seed. The page must show, for every scenario and metric,
exactly the values of the two ``metrics.parquet`` files (read here independently with pandas),
their difference and relative change, the data identity of each run, and one figure; and it must
display in a browser without error.
"""

from __future__ import annotations

import math
import re
import shutil
from html.parser import HTMLParser

import pandas as pd
import pytest
from click.testing import CliRunner

from mpvbench.cli import cli
from mpvbench.report import build_comparison, build_report
from mpvbench.report.compare import comparison_table
from mpvbench.simulate.study import run_study, store_identity
from tests.report._browser import browser_missing_reason, load_page
from tests.simulate._two_stores import RELEASE_B, SEEDS, make_store, short_demo_study

PAPER = ("paper_vm_pu", "paper_gl_mwh", "paper_tl_percent", "paper_ll_percent")


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """(run A folder, run B folder, store A, store B): B is the CLI re-run of A on store B."""
    root = tmp_path_factory.mktemp("compare")
    store_a = make_store(root / "a", SEEDS[0])
    store_b = make_store(root / "b", SEEDS[1], release_id=RELEASE_B)
    run_a = root / "results" / "demo"
    run_study(short_demo_study(), store=store_a, out=run_a, progress=False)
    run_b = root / "results" / "demo-b"
    res = CliRunner().invoke(
        cli, ["simulate", "--rerun", str(run_a), "--store", str(store_b.path), "--out", str(run_b)]
    )
    assert res.exit_code == 0, res.output
    return run_a, run_b, store_a, store_b


class _Tables(HTMLParser):
    """The text of every cell of every ``<table>``, by the table's class."""

    def __init__(self):
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self._table = self._row = self._cell = None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self._table = self.tables.setdefault(dict(attrs).get("class") or "", [])
        elif tag == "tr" and self._table is not None:
            self._row = []
            self._table.append(self._row)
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _tables(page: str) -> dict[str, list[list[str]]]:
    parser = _Tables()
    parser.feed(page)
    return parser.tables


def test_side_by_side_page_shows_both_runs(two_runs):
    run_a, run_b, store_a, store_b = two_runs
    res = CliRunner().invoke(cli, ["report", str(run_a), "--compare", str(run_b)])
    assert res.exit_code == 0, res.output
    path = run_a / "compare-demo-b.html"
    assert res.output.strip() == str(path)
    page = path.read_text(encoding="utf-8")
    tables = _tables(page)

    # the metrics table: header, then one row per scenario and metric
    rows = tables["compare"]
    assert rows[0] == [
        "scenario",
        "parameters",
        "metric",
        "run A",
        "run B",
        "difference",
        "change [%]",
    ]
    shown = {(r[0], r[2]): r for r in rows[1:]}
    a = pd.read_parquet(run_a / "metrics.parquet").set_index("scenario_id")
    b = pd.read_parquet(run_b / "metrics.parquet").set_index("scenario_id")
    differ = 0
    for sid in a.index:
        for metric in PAPER + ("vm_max_pu", "reverse_flow_mwh", "self_sufficiency"):
            row = shown[(sid, metric)]
            va, vb = float(a.at[sid, metric]), float(b.at[sid, metric])
            assert float(row[3]) == pytest.approx(va, rel=1e-5)  # printed with 6 digits
            assert float(row[4]) == pytest.approx(vb, rel=1e-5)
            assert float(row[5]) == pytest.approx(vb - va, rel=1e-3, abs=1e-9)
            if va != 0:
                assert float(row[6]) == pytest.approx(100 * (vb - va) / abs(va), rel=1e-2)
            differ += va != vb
    assert differ > 0, "the two stores gave identical metrics: the comparison shows nothing"
    assert {r[1] for r in rows[1:]} == {"strategy=PV-BES-1", "strategy=PV-BES-2"}

    # the data identity of each run
    ident = {r[0]: r[1:] for r in tables["identity"][1:]}
    assert ident["store"] == [str(store_a.path.resolve()), str(store_b.path.resolve())]
    assert ident["release ids"] == ["none", RELEASE_B]
    assert ident["profiles sha256"] == [
        store_identity(store_a)["profiles_sha256"],
        store_identity(store_b)["profiles_sha256"],
    ]
    assert "Both runs ran the same study." in page

    alts = re.findall(r'<img src="data:image/png;base64,[^"]+" alt="([^"]*)">', page)
    assert alts == ["paper metrics per scenario, run A and run B"]
    assert "<script" not in page and "http" not in page.split("<body>")[1]


def test_two_positional_folders_are_the_same_page(two_runs, tmp_path):
    run_a, run_b, _, _ = two_runs
    out = tmp_path / "c.html"
    res = CliRunner().invoke(cli, ["report", str(run_a), str(run_b), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert res.output.strip() == str(out)
    via_option = build_comparison(run_a, run_b, tmp_path / "d.html")
    assert (
        _tables(out.read_text(encoding="utf-8"))["compare"]
        == _tables(via_option.read_text(encoding="utf-8"))["compare"]
    )


def test_different_studies_are_named_on_the_page(two_runs, tmp_path):
    run_a, run_b, _, _ = two_runs
    other = tmp_path / "other"
    shutil.copytree(run_b, other)
    toml = (other / "study.toml").read_text(encoding="utf-8")
    assert "\nseed = 7\n" in toml
    (other / "study.toml").write_text(toml.replace("\nseed = 7\n", "\nseed = 8\n"), "utf-8")
    page = build_comparison(run_a, other, tmp_path / "c.html").read_text(encoding="utf-8")
    assert "The studies differ: seed: 7 in A, 8 in B." in page


def test_single_folder_report_is_unchanged(two_runs):
    run_a, _, _, _ = two_runs
    page = build_report(run_a).read_text(encoding="utf-8")
    assert "two runs compared" not in page and 'class="compare"' not in page
    assert "<h2>Metrics</h2>" in page


def test_relative_change_by_hand():
    """Difference and change of a hand-made pair: (3 - 2) / 2 = 50 %, a 0 -> 0 pair is 0 %."""
    ma = pd.DataFrame({"scenario_id": ["x", "y"], "paper_gl_mwh": [2.0, 0.0]})
    mb = pd.DataFrame({"scenario_id": ["y", "x"], "paper_gl_mwh": [0.0, 3.0]})
    table = comparison_table(ma, mb).set_index("scenario_id")
    assert table.at["x", "difference"] == 1.0 and table.at["x", "relative_percent"] == 50.0
    assert table.at["y", "relative_percent"] == 0.0
    only_b = comparison_table(ma.assign(paper_gl_mwh=[0.0, 0.0]), mb)
    assert math.isnan(only_b.set_index("scenario_id").at["x", "relative_percent"])


def test_compare_with_no_results_folder_is_one_line(two_runs, tmp_path):
    run_a, _, _, _ = two_runs
    res = CliRunner().invoke(cli, ["report", str(run_a), "--compare", str(tmp_path)])
    assert res.exit_code == 1
    assert res.output.strip() == f"Error: {tmp_path} is not a results folder: study.toml is missing"
    assert len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    res = CliRunner().invoke(cli, ["report", str(run_a), str(run_a), "--compare", str(tmp_path)])
    assert res.exit_code == 2 and "OTHER_DIR or --compare" in res.output


_NO_BROWSER = browser_missing_reason()


@pytest.mark.skipif(_NO_BROWSER is not None, reason=f"headless browser test: {_NO_BROWSER}")
def test_comparison_in_headless_chromium(two_runs, tmp_path):
    run_a, run_b, _, _ = two_runs
    seen = load_page(build_comparison(run_a, run_b, tmp_path / "c.html"))
    assert seen["errors"] == [], seen["errors"]
    assert len(seen["images"]) == 1
    assert all(complete and w > 0 for _, w, complete in seen["images"]), seen["images"]
    assert seen["title"].endswith("mpvbench report")

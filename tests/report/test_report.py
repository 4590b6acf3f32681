"""``mpvbench report``: the HTML page of real results folders, checked in headless Chromium.

The results come from real (short) runs of the paper's case studies 2 and 3 and of a small beta x
gamma1 sweep, so every figure of the report is drawn from tables that ``mpvbench simulate``
wrote. The browser test opens the page in Debian's chromium through chromedriver and checks what
a reader would see: no console error, every image decoded (natural width > 0). A guard page with
a broken image proves that the check can fail.
"""

from __future__ import annotations

import dataclasses
import re

import pytest
from click.testing import CliRunner

from mpvbench.cli import cli
from mpvbench.report import build_report
from mpvbench.simulate.cases import case_study
from mpvbench.simulate.config import StudyConfig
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
    assert "Heat maps of the first 1 of 3 scenarios" in page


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

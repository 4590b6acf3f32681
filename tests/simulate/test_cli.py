"""``mpvbench simulate`` as a user meets it: help, exit codes, one-line errors, a short run."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from mpvbench.cli import cli

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def runner(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPVBENCH_STORE", str(tmp_path / "no-store"))
    return CliRunner()


def test_help_has_examples(runner):
    res = runner.invoke(cli, ["simulate", "-h"])
    assert res.exit_code == 0
    assert "mpvbench simulate examples/study.toml" in res.output
    assert "--case" in res.output and "--outputs" in res.output and "--overwrite" in res.output


def test_missing_study_file(runner):
    res = runner.invoke(cli, ["simulate", "nope.toml"])
    assert res.exit_code == 1
    assert res.output.strip() == "Error: study file not found: nope.toml"


def test_bad_key_is_one_line_error(runner, tmp_path):
    (tmp_path / "s.toml").write_text("[base]\nbetta = 0.5\n")
    res = runner.invoke(cli, ["simulate", "s.toml"])
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("Error: s.toml: base.betta: unknown key (known: ")
    assert "Traceback" not in res.output


def test_bad_value_is_one_line_error(runner, tmp_path):
    (tmp_path / "s.toml").write_text("[base.bes]\nsoc_min = 0.95\n")
    res = runner.invoke(cli, ["simulate", "s.toml"])
    assert res.exit_code == 1
    assert "base.bes.soc_min, soc_max: must satisfy soc_min < soc_max" in res.output


def test_study_or_case_required(runner):
    assert runner.invoke(cli, ["simulate"]).exit_code == 2
    res = runner.invoke(cli, ["simulate", "x.toml", "--case", "1"])
    assert res.exit_code == 2 and "either a STUDY file or --case" in res.output


def test_explicit_missing_store_is_an_error(runner, tmp_path):
    res = runner.invoke(cli, ["simulate", "--case", "2", "--store", str(tmp_path / "nothing")])
    assert res.exit_code == 1
    assert "no store here" in res.output


def test_example_study_file_is_valid():
    from mpvbench.simulate.config import load_study

    study = load_study(REPO / "examples" / "study.toml")
    assert study.n_scenarios == 6


@pytest.mark.slow
def test_case3_short_run_writes_folder_and_summary(runner, tmp_path):
    pytest.importorskip("mpvbench.simulate.engine")
    res = runner.invoke(cli, ["simulate", "--case", "3", "--steps", "4", "--out", "res"])
    assert res.exit_code == 0, res.output
    assert "SimBench PV profiles" in res.output  # the store fallback is announced
    for sid in ("s0001", "s0002", "s0003"):
        assert sid in res.output
    out = tmp_path / "res"
    metrics = pd.read_parquet(out / "metrics.parquet")
    assert list(metrics.scenario_id) == ["s0001", "s0002", "s0003"]
    assert (metrics.n_steps == 4).all()
    assert len(pd.read_parquet(out / "bus.parquet")) == 3 * 4 * 15
    # the same study again: the folder already holds it, nothing to run
    again = runner.invoke(cli, ["simulate", "--case", "3", "--steps", "4", "--out", "res"])
    assert again.exit_code == 0 and "already holds" in again.output
    # another study into the same folder is refused, naming what differs; --overwrite replaces
    other = runner.invoke(cli, ["simulate", "--case", "3", "--steps", "3", "--out", "res"])
    assert other.exit_code == 1 and "different study" in other.output
    assert "base.n_steps: 4 there, 3 now" in other.output
    assert other.output.strip().splitlines()[-1].startswith("Error: ")
    ok = runner.invoke(
        cli,
        ["simulate", "--case", "3", "--steps", "3", "--out", "res", "--overwrite"],
    )
    assert ok.exit_code == 0, ok.output

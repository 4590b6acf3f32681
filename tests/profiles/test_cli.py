"""``mpvbench profiles`` as a user meets it: help, errors, export, a second run."""

from __future__ import annotations

import pandas as pd
import pytest
from click.testing import CliRunner

from mpvbench.cli import cli


@pytest.fixture
def runner():
    return CliRunner()


def test_help_has_an_example(runner):
    res = runner.invoke(cli, ["profiles", "-h"])
    assert res.exit_code == 0
    assert "mpvbench profiles --store" in res.output and "--freq" in res.output
    assert "profiles" in runner.invoke(cli, ["--help"]).output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--resolution", "7min"], "Error: resolution: must be between 1min and 1D"),
        (["--freq", "banana"], "Error: resolution: not a duration: 'banana'"),
        (["--export", "out.xlsx"], "Error: --export: out.xlsx must end in .parquet or .csv"),
    ],
)
def test_bad_options_are_one_line_errors(runner, fresh_store, args, message):
    res = runner.invoke(cli, ["profiles", "--store", str(fresh_store.path), *args])
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message)
    assert "Traceback" not in res.output


def test_no_store_is_an_error(runner, tmp_path):
    res = runner.invoke(cli, ["profiles", "--store", str(tmp_path / "nothing")])
    assert res.exit_code == 1 and res.output.startswith("Error: ") and "no store here" in res.output


def test_build_export_and_rerun(runner, fresh_store, tmp_path):
    out = tmp_path / "p.csv"
    res = runner.invoke(
        cli, ["profiles", "--store", str(fresh_store.path), "--freq", "30min", "--export", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "flags table is empty" in res.output and "written" in res.output
    # one line per system: readings, measured/filled/missing, energy, and the counter beside it
    lines = res.output.split("per system:")[1].splitlines()
    systems = set(fresh_store.systems()["system_id"])
    described = {x.split(":")[0] for x in lines if x and not x.startswith(" ")} & systems
    assert described == systems
    (tasmota,) = [x for x in lines if x.startswith("pf-tasmota: ")]
    assert "measured" in tasmota and "filled" in tasmota and "missing" in tasmota
    assert "counter" in tasmota and "kWh" in tasmota
    csv = pd.read_csv(out)
    assert list(csv.columns)[:7] == [
        "system_id",
        "ts",
        "p_w",
        "e_wh",
        "source",
        "coverage",
        "fill_reason",
    ]
    assert len(csv) == len(fresh_store.profiles())
    assert pd.to_datetime(csv["ts"]).dt.minute.isin([0, 30]).all()
    again = runner.invoke(
        cli,
        [
            "profiles",
            "--store",
            str(fresh_store.path),
            "--freq",
            "30min",
            "--export",
            str(tmp_path / "p.parquet"),
        ],
    )
    assert again.exit_code == 0 and "unchanged" in again.output
    parquet = pd.read_parquet(tmp_path / "p.parquet")
    assert len(parquet) == len(csv) and str(parquet["ts"].dt.tz) == "UTC"

"""``mpvbench simulate --rerun``: the study of a results folder run again on another store.

Two sample stores of different seeds stand for two releases of the data; the demo study (cut to
16 steps and two strategies) runs on the first and is re-run from its results folder on the
second. What must hold: the re-run runs the very study (study.toml as run), its run.json names
the new store, its release ids and its profiles' hash, and the metrics follow the new data.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import pandas as pd
import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.ingest import ingest
from mpvbench.simulate.study import open_results, run_study, store_identity
from tests.simulate._two_stores import RELEASE_B, SEEDS, make_store, short_demo_study


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """(results folder of the run on store A, store A, store B)."""
    root = tmp_path_factory.mktemp("rerun")
    store_a = make_store(root / "a", SEEDS[0])
    store_b = make_store(root / "b", SEEDS[1], release_id=RELEASE_B)
    out = root / "results" / "demo"
    run_study(short_demo_study(), store=store_a, out=out, progress=False)
    return out, store_a, store_b


@pytest.fixture
def runner(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPVBENCH_STORE", str(tmp_path / "no-store"))
    return CliRunner()


def test_run_json_records_release_ids(first_run):
    out, store_a, _ = first_run
    store = json.loads((out / "run.json").read_text(encoding="utf-8"))["store"]
    assert store["release_ids"] == []  # a sample store: ingested from no release
    assert store["profiles_sha256"] == store_identity(store_a)["profiles_sha256"]


def test_rerun_on_second_store(first_run, runner):
    out, store_a, store_b = first_run
    res = runner.invoke(cli, ["simulate", "--rerun", str(out), "--store", str(store_b.path)])
    assert res.exit_code == 0, res.output
    digest_b = store_identity(store_b)["profiles_sha256"]
    rerun = out.parent / f"demo-rerun-{digest_b[:8]}"
    assert f"2 scenarios written to {rerun}" in res.output

    before, after = open_results(out), open_results(rerun)
    assert after.config.to_dict() == before.config.to_dict()
    assert after.identity["store"]["path"] == str(store_b.path.resolve())
    assert after.identity["store"]["release_ids"] == [RELEASE_B]
    assert after.identity["store"]["profiles_sha256"] == digest_b
    assert digest_b != before.identity["store"]["profiles_sha256"]
    # both runs took their MPV profiles from their store, not from the SimBench stand-in
    for result in (before, after):
        assert set(result.scenarios["profile_source_used"]) == {"store"}
    # other weather in the sample -> other MPV generation -> other grid losses and voltages
    a = before.metrics.set_index("scenario_id")
    b = after.metrics.set_index("scenario_id")
    assert list(a.index) == list(b.index) == ["s0001", "s0002"]
    assert (a["mpv_mwh"] - b["mpv_mwh"]).abs().min() > 1e-6
    # the grid, loads and PV systems are the same in both runs
    pd.testing.assert_series_equal(a["load_mwh"], b["load_mwh"])

    # the re-run folder holds a finished study: running the same re-run again computes nothing
    again = runner.invoke(cli, ["simulate", "--rerun", str(out), "--store", str(store_b.path)])
    assert again.exit_code == 0, again.output
    assert "already holds this study" in again.output


def test_rerun_into_given_out(first_run, runner, tmp_path):
    out, _, store_b = first_run
    target = tmp_path / "elsewhere"
    res = runner.invoke(
        cli,
        ["simulate", "--rerun", str(out), "--store", str(store_b.path), "--out", str(target)],
    )
    assert res.exit_code == 0, res.output
    assert (target / "metrics.parquet").is_file()


def test_rerun_on_same_store_says_so(first_run, runner, tmp_path):
    out, store_a, _ = first_run
    target = tmp_path / "same"
    res = runner.invoke(
        cli,
        ["simulate", "--rerun", str(out), "--store", str(store_a.path), "--out", str(target)],
    )
    assert res.exit_code == 0, res.output
    assert "holds the same profile data" in res.output
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "metrics.parquet"), pd.read_parquet(target / "metrics.parquet")
    )


def test_rerun_of_folder_without_study_is_one_line(runner, tmp_path, first_run):
    _, _, store_b = first_run
    empty = tmp_path / "empty"
    empty.mkdir()
    res = runner.invoke(cli, ["simulate", "--rerun", str(empty), "--store", str(store_b.path)])
    assert res.exit_code == 1
    assert res.output.strip() == f"Error: --rerun {empty}: holds no study (study.toml is missing)"
    res = runner.invoke(cli, ["simulate", "--rerun", "nope", "--store", str(store_b.path)])
    assert res.output.strip() == "Error: --rerun nope: no such results folder"


@pytest.mark.parametrize(
    "extra, message",
    [
        ([], "--rerun needs the --store"),
        (["--store", "s", "--case", "2"], "drop STUDY/--case"),
        (["--store", "s", "--steps", "4"], "drop --steps/--conventions"),
    ],
)
def test_rerun_usage_errors(runner, tmp_path, extra, message):
    res = runner.invoke(cli, ["simulate", "--rerun", str(tmp_path), *extra])
    assert res.exit_code == 2
    assert message in res.output and "Traceback" not in res.output


def test_results_without_release_ids_still_resume(first_run, tmp_path):
    """A folder whose run.json predates release ids is the same study, not a different one."""
    out, store_a, _ = first_run
    old = tmp_path / "old"
    shutil.copytree(out, old)
    doc = json.loads((old / "run.json").read_text(encoding="utf-8"))
    del doc["store"]["release_ids"]
    (old / "run.json").write_text(json.dumps(doc), encoding="utf-8")
    result = run_study(short_demo_study(), store=store_a, out=old, progress=False)
    assert result.n_computed == 0


@pytest.mark.shared
def test_run_json_pins_the_release_a_store_was_ingested_from(mpvbench_release, tmp_path):
    """The 2024-08 release ingested: a study's run.json names it among the store's releases."""
    ingest(mpvbench_release, store=tmp_path / "store", progress=False)
    store = mpvbench.open_store(tmp_path / "store")
    study = short_demo_study()
    study = dataclasses.replace(
        study,
        base=dataclasses.replace(study.base, n_steps=2, profile_source="simbench"),
        sweep={},
    )
    result = run_study(study, store=store, out=tmp_path / "results", progress=False)
    doc = json.loads((result.path / "run.json").read_text(encoding="utf-8"))
    assert doc["store"]["release_ids"] == ["mpvbench-2024-08-01"]
    assert doc["store"]["release_ids"] == sorted(
        store.sql("SELECT DISTINCT release_id FROM releases")["release_id"]
    )

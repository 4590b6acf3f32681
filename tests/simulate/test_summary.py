"""The Monte Carlo spread per sweep point (``summary.parquet``), ``simulate --repeats`` and the
report's table of it.

The witness is DuckDB's own aggregates over the results folder's ``metrics.parquet`` joined to
``scenarios.parquet`` by the swept parameters (``avg``, ``stddev_samp``, ``quantile_cont`` - the
same linear interpolation between order statistics as numpy's default), not the code under test.
"""

from __future__ import annotations

import duckdb
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from mpvbench.cli import cli
from mpvbench.simulate import StudyConfig, open_results, run_study
from mpvbench.validate.schemas import arrow_to_pandas, validate_frame

REPEATS = 5


@pytest.fixture(scope="module")
def repeated(tmp_path_factory):
    out = tmp_path_factory.mktemp("repeated") / "results"
    study = StudyConfig(
        name="spread",
        base={"grid": "1-LV-rural1--2-sw", "start": "2016-07-01T10:00", "n_steps": 4},
        sweep={"beta": [0.5, 1.0], "gamma2_wp": [800.0, 2000.0]},
        repeats=REPEATS,
        outputs="metrics",
        seed=3,
    )
    return run_study(study, out=out, progress=False)


def test_summary_equals_duckdb_aggregates(repeated):
    spread = pd.read_parquet(repeated.path / "summary.parquet")
    table = arrow_to_pandas(pq.read_table(repeated.path / "summary.parquet"))
    assert validate_frame("summary", table) == []
    assert set(spread["point"]) == {0, 1, 2, 3}
    assert (spread["n"] == REPEATS).any()
    folder = repeated.path.as_posix()
    for metric in ("vm_max_pu", "gl_mwh", "mpv_mwh", "trafo_loading_max_percent"):
        witness = duckdb.sql(
            f"""SELECT s.beta, s.gamma2_wp, count(*) AS n, avg(m.{metric}) AS mean,
                   stddev_samp(m.{metric}) AS std, min(m.{metric}) AS min,
                   quantile_cont(m.{metric}, 0.05) AS p5, quantile_cont(m.{metric}, 0.5) AS p50,
                   quantile_cont(m.{metric}, 0.95) AS p95, max(m.{metric}) AS max
                FROM '{folder}/metrics.parquet' m JOIN '{folder}/scenarios.parquet' s
                USING (scenario_id) GROUP BY ALL ORDER BY 1, 2"""
        ).df()
        ours = spread[spread["metric"] == metric].sort_values(["beta", "gamma2_wp"])
        assert (witness["n"].to_numpy() == REPEATS).all()
        np.testing.assert_array_equal(ours["n"], witness["n"])
        for stat in ("mean", "std", "min", "p5", "p50", "p95", "max"):
            # the same values summed or interpolated in another order: a few ulp; the standard
            # deviation of values ~1 pu that differ by ~3e-5 loses about eps * (1 / 3e-5) ~ 1e-11
            # relative to cancellation, however it is summed
            rtol = 1e-9 if stat == "std" else 1e-12
            np.testing.assert_allclose(
                ours[stat].to_numpy(), witness[stat].to_numpy(), rtol=rtol, err_msg=stat
            )
    # the repetitions differ (independent placements): MPV energy has a spread at beta = 0.5
    half = spread[(spread["metric"] == "mpv_mwh") & (spread["beta"] == 0.5)]
    assert (half["max"] > half["min"]).all()


def test_summary_of_the_folder_and_in_memory_agree(repeated):
    again = open_results(repeated.path).summary()
    pd.testing.assert_frame_equal(again, pd.read_parquet(repeated.path / "summary.parquet"))
    study = repeated.config
    in_memory = run_study(study, progress=False)
    pd.testing.assert_frame_equal(in_memory.summary(), again, check_dtype=False)


def test_a_study_without_repeats_writes_no_summary(tmp_path):
    study = StudyConfig(
        base={"grid": "1-LV-rural1--2-sw", "start": "2016-07-01", "n_steps": 2},
        outputs="metrics",
    )
    result = run_study(study, out=tmp_path / "r", progress=False)
    assert not (tmp_path / "r" / "summary.parquet").exists()
    one = result.summary()
    assert set(one["n"]) <= {0, 1} and one["std"].isna().all()  # 0: a metric without a value
    np.testing.assert_array_equal(
        one.set_index("metric").loc["vm_max_pu", "mean"], result.metrics["vm_max_pu"].iloc[0]
    )


def test_cli_repeats_prints_the_spread_and_the_report_shows_it(tmp_path):
    runner = CliRunner()
    out = tmp_path / "case2"
    res = runner.invoke(
        cli,
        ["simulate", "--case", "2", "--steps", "2", "--repeats", "3", "--out", str(out)],
        env={"MPVBENCH_STORE": str(tmp_path / "no-store")},
    )
    assert res.exit_code == 0, res.output
    assert "over 3 repetitions per sweep point" in res.output
    spread = pd.read_parquet(out / "summary.parquet")
    assert (spread["n"] <= 3).all() and (spread["n"] == 3).any()
    assert len(pd.read_parquet(out / "metrics.parquet")) == 4 * 3
    from mpvbench.report import build_report

    page = build_report(out, baseline="none").read_text(encoding="utf-8")
    assert "Spread over the Monte Carlo repetitions" in page
    res = runner.invoke(
        cli, ["simulate", "--rerun", str(out), "--store", str(tmp_path), "--repeats", "2"]
    )
    assert res.exit_code == 2 and "--repeats" in res.output

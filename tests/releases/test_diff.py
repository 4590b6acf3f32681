"""``mpvbench diff``: the 2024-08 release against a modified copy, and shifted rows.

The expected changes are computed from the CSV files themselves (which cells the modification
touched, and their UTC months under the release's documented UTC+01:00 convention), not from the
stores the code under test reads.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.errors import StoreError
from mpvbench.ingest import ingest
from mpvbench.releases import diff_stores

SYSTEMS = ["1a", "1b", "2a", "2b", "1c"]
RELEASE_UTC_OFFSET = pd.Timedelta(hours=1)  # naive stamps are UTC+01:00 (datasets/README.md)


def _read(path) -> pd.DataFrame:
    return pd.read_csv(path, dtype={"time": str})


def _write(df: pd.DataFrame, path) -> None:
    df.to_csv(path, index=False, float_format="%.17g")


@pytest.fixture(scope="module")
def two_stores(mpvbench_release, tmp_path_factory):
    """Store A: the release as published. Store B: March 2024 of 1a revised (+10 % on every
    non-zero value), and August 2024 (UTC) added for every system (July's values again)."""
    root = tmp_path_factory.mktemp("diff")
    p = _read(mpvbench_release / "p_watt.csv")
    t = _read(mpvbench_release / "t_celsius.csv")
    raw_a = root / "a"
    raw_a.mkdir()
    _write(p, raw_a / "p_watt.csv")
    _write(t, raw_a / "t_celsius.csv")

    local = pd.to_datetime(p["time"])
    march = (local >= "2024-03-01") & (local < "2024-04-01")
    p_b = p.copy()
    p_b.loc[march, "1a"] = p.loc[march, "1a"] * 1.1
    revised = p_b["1a"].to_numpy() != p["1a"].to_numpy()
    revised_utc_months = set((local[revised] - RELEASE_UTC_OFFSET).dt.strftime("%Y-%m"))
    # August 2024 in UTC is 2024-08-01 01:00 to 2024-09-01 00:45 at UTC+01:00
    aug_local = pd.date_range("2024-08-01 01:00", "2024-09-01 00:45", freq="15min")
    july = (local >= "2024-07-01") & (local < "2024-08-01")  # 31 days of values, re-stamped
    assert july.sum() == len(aug_local) == 31 * 96
    extra_p = p.loc[july].copy()
    extra_p["time"] = aug_local.strftime("%Y-%m-%d %H:%M:%S")
    extra_t = t.loc[july].copy()
    extra_t["time"] = extra_p["time"].to_numpy()
    raw_b = root / "b"
    raw_b.mkdir()
    _write(pd.concat([p_b, extra_p]), raw_b / "p_watt.csv")
    _write(pd.concat([t, extra_t]), raw_b / "t_celsius.csv")
    for meta in mpvbench_release.glob("*.md"):  # same metadata in both
        for raw in (raw_a, raw_b):
            (raw / meta.name).write_bytes(meta.read_bytes())

    stores = {}
    for name, raw in (("a", raw_a), ("b", raw_b)):
        report = ingest(raw, store=root / f"store-{name}", progress=False)
        assert report.ok
        stores[name] = mpvbench.open_store(root / f"store-{name}")
    return stores["a"], stores["b"], int(revised.sum()), revised_utc_months, len(aug_local)


@pytest.mark.shared
@pytest.mark.slow
def test_diff_reports_exactly_the_revised_and_the_added_month(two_stores):
    a, b, n_revised, revised_months, n_added = two_stores
    assert revised_months == {"2024-03"} and n_revised > 1000  # a blind test would see 0
    d = diff_stores(a, b)
    assert not d.identical
    assert d.systems_added == d.systems_removed == d.system_changes == []
    m = d.months
    assert sorted(zip(m.system_id, m.month, m.change)) == sorted(
        [("1a", "2024-03", "changed")] + [(s, "2024-08", "added") for s in SYSTEMS]
    )
    rev = m[m.change == "changed"].iloc[0]
    assert rev.revised_p_w == n_revised
    assert rev.revised_temp_c == rev.revised_e_wh == rev.rows_added == rev.rows_removed == 0
    assert rev.rows_a == rev.rows_b == 31 * 96
    assert pd.isna(rev.shift_s)  # a scaling is no time shift
    peak_1a_march = pd.DataFrame(
        a.sql(
            "SELECT max(p_w) AS m FROM readings WHERE system_id = '1a' "
            "AND ts >= '2024-03-01' AND ts < '2024-04-01'"
        )
    ).m.iloc[0]
    assert rev.max_abs_delta_p_w == pytest.approx(0.1 * peak_1a_march, rel=1e-12)
    added = m[m.change == "added"]
    assert (added.rows_b == n_added).all() and (added.rows_added == n_added).all()
    assert (added.rows_a == 0).all()
    assert d.months_compared == 5 * 12  # 2023-08 .. 2024-07 for five systems


@pytest.mark.shared
@pytest.mark.slow
def test_diff_of_a_store_with_itself_is_empty(two_stores):
    a, *_ = two_stores
    d = diff_stores(a, a)
    assert d.identical and d.months.empty
    assert "no change" in d.summary()


@pytest.mark.shared
@pytest.mark.slow
def test_diff_cli_table_and_json(two_stores):
    a, b, n_revised, _, n_added = two_stores
    runner = CliRunner()
    res = runner.invoke(cli, ["diff", str(a.path), str(b.path), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["identical"] is False
    changed = [r for r in doc["months"] if r["change"] == "changed"]
    assert [(r["system_id"], r["month"], r["revised_p_w"]) for r in changed] == [
        ("1a", "2024-03", n_revised)
    ]
    assert sum(r["rows_added"] for r in doc["months"] if r["change"] == "added") == 5 * n_added
    text = runner.invoke(cli, ["diff", str(a.path), str(b.path)])
    assert text.exit_code == 0
    assert "5 system-months added, 0 removed, 1 changed of 60 in both" in text.stdout


def _wide_store(tmp_path, name: str, values: pd.DataFrame):
    raw = tmp_path / f"raw-{name}"
    raw.mkdir()
    values.to_csv(raw / "p_watt.csv", index=False)
    ingest(raw, store=tmp_path / name, progress=False)
    return mpvbench.open_store(tmp_path / name)


def test_shifted_rows_are_reported_as_a_shift(tmp_path):
    """Three days of a clear-sky-like bell; in B, the second day's values are 30 min later."""
    stamps = pd.date_range("2024-05-01 00:00", periods=3 * 96, freq="15min")
    hours = stamps.hour + stamps.minute / 60
    bell = np.clip(np.sin((hours - 6) / 13 * np.pi), 0, None) * 500 * (1 + stamps.day / 100)
    a = pd.DataFrame({"time": stamps.strftime("%Y-%m-%d %H:%M:%S"), "1a": bell.round(2)})
    b = a.copy()
    day2 = np.asarray(stamps.day == 2)
    shifted = np.roll(bell.round(2), 2)  # 2 intervals = 30 min later
    b.loc[day2, "1a"] = shifted[day2]
    d = diff_stores(_wide_store(tmp_path, "a", a), _wide_store(tmp_path, "b", b))
    (row,) = d.months.itertuples()
    assert row.change == "changed" and row.month == "2024-05"  # 00:00 at UTC+1 is still night
    assert row.shift_s == 1800.0
    assert row.revised_p_w > 40 and row.shifted_rows >= 0.9 * row.revised_p_w


def test_diff_names_a_missing_store(tmp_path):
    with pytest.raises(StoreError, match="no store here"):
        diff_stores(tmp_path / "none", tmp_path / "none")


def test_diff_cli_error_is_one_line(tmp_path):
    res = CliRunner().invoke(cli, ["diff", str(tmp_path / "a"), str(tmp_path / "b")])
    assert res.exit_code == 1
    assert res.stderr == f"Error: {tmp_path / 'a'}: no store here\n"
    helped = CliRunner().invoke(cli, ["diff", "-h"])
    assert helped.exit_code == 0 and "mpvbench diff store-0902/ store-0924/" in helped.output

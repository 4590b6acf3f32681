"""End to end on the project's own sample: every file's accounting against the answer key."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    from mpvbench.sample import generate_sample

    base = tmp_path_factory.mktemp("sample")
    generate_sample(base / "raw", seed=11, days=7)
    key = json.loads((base / "raw" / "answer_key.json").read_text())
    result = CliRunner().invoke(
        cli, ["ingest", str(base / "raw"), "--store", str(base / "store"), "--json"]
    )
    assert result.exit_code == 0, result.output
    return base, key, json.loads(result.stdout)


def _polled(counts: dict) -> bool:
    """A log whose device stamps more coarsely than it is polled (the sample's curl loop)."""
    return "stamp_field" in counts


def test_accounting_invariant_per_file(sample):
    base, key, report = sample
    store = mpvbench.open_store(base / "store")
    assert store.check() == []
    ingests = store.ingests().set_index("path")
    for rel, counts in key["counts"].items():
        if _polled(counts):
            continue  # test_polled_plug_samples_are_one_reading_per_minute
        row = ingests.loc[(base / "raw" / rel).resolve().as_posix()]
        assert row.status == "ok"
        assert (
            row.rows_read
            == row.rows_accepted + row.rows_quarantined + row.rows_duplicate + row.rows_skipped
        )
        assert row.rows_skipped == counts["skipped"], rel  # Tasmota STATE lines
        cells = counts.get("cells")  # wide files: one row per line and system
        expected_read = cells if cells is not None else counts["lines"]  # data lines
        assert row.rows_read == expected_read, rel
        per_line = cells // counts["lines"] if cells else 1
        assert row.rows_quarantined == counts["rejected"] * per_line, rel
        assert row.rows_duplicate == counts["duplicates"] * per_line, rel


def test_rejected_and_duplicate_lines_are_the_injected_ones(sample):
    base, key, _ = sample
    store = mpvbench.open_store(base / "store")
    for rel, counts in key["counts"].items():
        if _polled(counts):
            continue  # test_polled_plug_samples_are_one_reading_per_minute
        path = (base / "raw" / rel).resolve().as_posix()
        q = store.sql(
            "SELECT source_row, raw, reason FROM quarantine WHERE source_file = ?", [path]
        )
        assert sorted(q.source_row) == sorted(counts["rejected_lines"]), rel
        assert q.reason.str.len().min() > 0 if len(q) else True
        d = store.sql("SELECT source_row FROM duplicates WHERE source_file = ?", [path])
        assert sorted(d.source_row) == sorted(counts["duplicate_lines"]), rel


@pytest.mark.xfail(
    strict=True,
    reason="ingest stamps each Shelly Switch.GetStatus sample with its aenergy.minute_ts, so the "
    "second poll of a minute is quarantined as a conflicting reading (or counted as an exact "
    "duplicate) instead of being combined with the first into one reading of that minute "
    "(issue 16, item 1: the ingest side)",
)
def test_polled_plug_samples_are_one_reading_per_minute(sample):
    """The polled plug: only the corrupt lines are quarantined, only the exact copies are
    duplicates, and the samples that share a device minute are one reading per minute, with
    the minute as its averaging period (DESIGN.md, readings)."""
    base, key, _ = sample
    store = mpvbench.open_store(base / "store")
    polled = {rel: c for rel, c in key["counts"].items() if _polled(c)}
    assert polled  # the sample has a polled plug: the test is not blind
    for rel, counts in polled.items():
        path = (base / "raw" / rel).resolve().as_posix()
        q = store.sql("SELECT source_row FROM quarantine WHERE source_file = ?", [path])
        assert sorted(q.source_row) == sorted(counts["rejected_lines"]), rel
        d = store.sql("SELECT source_row FROM duplicates WHERE source_file = ?", [path])
        assert sorted(d.source_row) == sorted(counts["duplicate_lines"]), rel
        r = store.sql(
            "SELECT count(*) AS n, min(interval_s) AS lo, max(interval_s) AS hi FROM readings "
            "WHERE system_id = ?",
            [counts["system_id"]],
        )
        assert int(r.n.iloc[0]) == counts["readings"], rel
        assert r.lo.iloc[0] == r.hi.iloc[0] == 60.0, rel


def test_quarantine_keeps_the_raw_text(sample):
    base, key, _ = sample
    store = mpvbench.open_store(base / "store")
    rel = next(r for r, c in key["counts"].items() if c["rejected_lines"] and r.endswith(".jsonl"))
    lines = (base / "raw" / rel).read_text().splitlines()
    q = store.sql(
        "SELECT source_row, raw FROM quarantine WHERE source_file = ?",
        [(base / "raw" / rel).resolve().as_posix()],
    )
    for row in q.itertuples():
        assert row.raw == lines[row.source_row - 1]


def test_systems_and_readings(sample):
    base, key, report = sample
    store = mpvbench.open_store(base / "store")
    systems = store.systems().set_index("system_id")
    assert set(systems.index) == set(key["systems"])
    assert report["summary"]["systems"] == len(key["systems"])
    counts = store.sql("SELECT system_id, count(*) AS n FROM readings GROUP BY 1")
    assert set(counts.system_id) == set(key["systems"])
    ts = store.sql("SELECT min(ts) AS a, max(ts) AS b FROM readings")
    assert str(ts.a.dt.tz) == "UTC"


def test_second_ingest_adds_nothing(sample):
    base, _, _ = sample
    store = mpvbench.open_store(base / "store")
    before = store.manifest["generation"]
    result = CliRunner().invoke(cli, ["ingest", str(base / "raw"), "--store", str(base / "store")])
    assert result.exit_code == 0
    assert "nothing new: the store is unchanged" in result.stdout
    assert store.manifest["generation"] == before


@pytest.mark.slow
def test_worker_processes_give_the_same_store(sample, tmp_path):
    from mpvbench.ingest.pipeline import ingest
    from tests.store._compare import assert_same_store

    base, _, _ = sample
    report = ingest(
        base / "raw", store=tmp_path / "par", workers=2, parallel_min_bytes=0, progress=False
    )
    assert report.ok
    assert mpvbench.open_store(tmp_path / "par").check() == []
    assert_same_store(tmp_path / "par", base / "store")

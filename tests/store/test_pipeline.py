"""The ingest pipeline and the store, with a minimal reader defined here.

The reader under test is deliberately tiny (CSV ``ts,p``) so that every expected number below can
be checked by reading the fixture by eye.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.errors import IngestError, StoreLockedError
from mpvbench.ingest._types import Chunk
from mpvbench.ingest.pipeline import ingest


def read_tiny(path, ctx):
    if "broken" in path.name:
        raise IngestError(f"{path.name}: cannot be parsed at all")
    lines = path.read_text().splitlines()
    good, bad = [], []
    for number, line in enumerate(lines[1:], start=2):
        ts, _, p = line.partition(",")
        try:
            good.append((pd.Timestamp(ts).tz_convert("UTC"), float(p), number))
        except ValueError:
            bad.append((number, line, f"field 'p' or 'ts' unparseable: {line!r}"))
    readings = pd.DataFrame(
        {
            "system_id": ctx.system_id,
            "ts": pd.to_datetime([g[0] for g in good], utc=True),
            "p_w": [g[1] for g in good],
            "e_wh": np.nan,
            "temp_c": np.nan,
            "interval_s": np.nan,
            "source_row": np.array([g[2] for g in good], dtype=np.int64),
        }
    )
    rejects = pd.DataFrame(bad, columns=["source_row", "raw", "reason"])
    rejects["system_id"] = ctx.system_id
    yield Chunk(readings, rejects, len(lines) - 1)


@pytest.fixture
def tiny_format(monkeypatch):
    from mpvbench.ingest import readers

    monkeypatch.setitem(readers.READERS, "tiny", read_tiny)
    return "tiny"


@pytest.fixture
def raw(tmp_path):
    root = tmp_path / "raw"
    (root / "a").mkdir(parents=True)
    (root / "b").mkdir()
    (root / "a" / "x.csv").write_text(
        "ts,p\n"
        "2024-01-01T00:00:00Z,1\n"  # row 2 accepted
        "2024-01-01T00:00:10Z,2\n"  # row 3 accepted
        "2024-01-01T00:00:10Z,2\n"  # row 4 exact duplicate of row 3
        "2024-01-01T00:00:10Z,3\n"  # row 5 conflicts with row 3
        "bad,4\n"  # row 6 unparseable
    )
    (root / "a" / "y.csv").write_text(
        "ts,p\n"
        "2024-01-01T00:00:10Z,2\n"  # exact duplicate of x.csv row 3
        "2024-01-01T00:00:20Z,5\n"
        "2025-01-01T00:00:20Z,5\n"  # another year: another partition
    )
    (root / "b" / "z.csv").write_text("ts,p\n2024-01-01T00:00:10Z,2\n")
    return root


def test_accounting_and_deduplication(raw, tmp_path, tiny_format):
    report = ingest(raw, store=tmp_path / "store", format=tiny_format)
    by_file = {f.path: f for f in report.files}
    x, y, z = by_file["a/x.csv"], by_file["a/y.csv"], by_file["b/z.csv"]
    assert (x.rows_read, x.rows_accepted, x.rows_quarantined, x.rows_duplicate) == (5, 2, 2, 1)
    assert (y.rows_read, y.rows_accepted, y.rows_quarantined, y.rows_duplicate) == (3, 2, 0, 1)
    assert (z.rows_read, z.rows_accepted) == (1, 1)  # another system: no duplicate
    store = mpvbench.open_store(tmp_path / "store")
    assert store.check() == []
    readings = store.readings()
    assert len(readings) == 5
    assert readings.ts.dt.tz is not None
    first = readings[(readings.system_id == "a") & (readings.ts == "2024-01-01T00:00:10Z")]
    assert first.p_w.tolist() == [2.0] and first.source_row.tolist() == [3]  # first one wins
    q = store.quarantine().set_index("source_row")
    assert q.loc[5, "raw"] == "2024-01-01T00:00:10Z,3"
    assert "conflicting reading" in q.loc[5, "reason"] and "row 3" in q.loc[5, "reason"]
    assert q.loc[6, "raw"] == "bad,4"
    parts = sorted(
        p.parent.relative_to(tmp_path / "store").as_posix()
        for p in (tmp_path / "store" / "readings").rglob("*.parquet")
    )
    assert "readings/system_id=a/year=2025" in parts and "readings/system_id=b/year=2024" in parts


def test_second_run_adds_nothing(raw, tmp_path, tiny_format):
    store = mpvbench.open_store(tmp_path / "store")
    ingest(raw, store=store, format=tiny_format)
    generation = store.manifest["generation"]
    again = ingest(raw, store=store, format=tiny_format)
    assert not again.committed
    assert {f.status for f in again.files} == {"already_ingested"}
    assert store.manifest["generation"] == generation
    (raw / "b" / "copy.csv").write_text((raw / "b" / "z.csv").read_text())
    third = ingest(raw, store=store, format=tiny_format)
    copy = next(f for f in third.files if f.path == "b/copy.csv")
    assert copy.status == "already_ingested" and "b/z.csv" in copy.message
    assert len(store.readings()) == 5


def test_overlap_with_the_store_across_ingests(raw, tmp_path, tiny_format):
    store = mpvbench.open_store(tmp_path / "store")
    ingest(raw, store=store, format=tiny_format)
    (raw / "a" / "later.csv").write_text("ts,p\n2024-01-01T00:00:00Z,1\n2024-01-01T00:00:20Z,9\n")
    report = ingest(raw, store=store, format=tiny_format)
    later = next(f for f in report.files if f.path == "a/later.csv")
    # row 2 equals the stored reading (exact duplicate); row 3 disagrees with y.csv (conflict)
    assert (later.rows_read, later.rows_accepted, later.rows_duplicate, later.rows_quarantined) == (
        2,
        0,
        1,
        1,
    )
    q = store.quarantine()
    assert "store already holds other values" in q[q.source_row == 3].reason.iloc[-1]
    assert store.check() == []


def test_a_failed_file_does_not_stop_the_others(raw, tmp_path, tiny_format):
    (raw / "a" / "broken.csv").write_text("ts,p\n")
    runner = CliRunner()
    result = runner.invoke(
        cli, ["ingest", str(raw), "--store", str(tmp_path / "store"), "--format", "tiny", "--json"]
    )
    assert result.exit_code == 1
    out = json.loads(result.stdout)
    assert out["summary"]["files_failed"] == 1 and out["summary"]["rows_accepted"] == 5
    assert "Error: a/broken.csv: broken.csv: cannot be parsed at all" in result.stderr
    assert "Traceback" not in result.output
    store = mpvbench.open_store(tmp_path / "store")
    ingests = store.ingests().set_index("status")
    assert "failed" in ingests.index and store.check() == []
    # the failed file is tried again next time (and fails again), the others are skipped
    again = ingest(raw, store=store, format=tiny_format)
    assert [f.status for f in again.files if f.status != "already_ingested"] == ["failed"]


def test_lock_held_by_another_ingest(raw, tmp_path, tiny_format):
    from mpvbench.store._lock import StoreLock

    root = tmp_path / "store"
    root.mkdir()
    waits = []
    with StoreLock(root, purpose="ingest"):
        with pytest.raises(StoreLockedError, match=f"locked by ingest in process {os.getpid()}"):
            ingest(raw, store=root, format=tiny_format, lock_timeout=0.2, on_wait=waits.append)
    assert len(waits) == 1 and "waiting up to 0.2 s" in waits[0] and "ingest in process" in waits[0]
    ingest(raw, store=root, format=tiny_format, lock_timeout=0)  # released: goes through


def test_orphans_of_a_crash_are_removed_and_foreign_files_kept(raw, tmp_path, tiny_format):
    store = mpvbench.open_store(tmp_path / "store")
    ingest(raw, store=store, format=tiny_format)
    part = tmp_path / "store" / "readings" / "system_id=a" / "year=2024"
    stray = part / "stray.parquet"  # not the store's: never deleted
    stray.write_bytes(b"PAR1")
    # what a killed transaction leaves: its journal, and a file under its id
    (tmp_path / "store" / ".txn").mkdir(exist_ok=True)
    (tmp_path / "store" / ".txn" / "20240101T000000Z-1-abcdef.json").write_text("{}")
    orphan = part / "20240101T000000Z-1-abcdef-00001.parquet"
    orphan.write_bytes(b"PAR1")
    assert set(store.leftovers()) == {
        "readings/system_id=a/year=2024/stray.parquet",
        "readings/system_id=a/year=2024/20240101T000000Z-1-abcdef-00001.parquet",
        ".txn/20240101T000000Z-1-abcdef.json",
    }
    assert store.check() == []  # invisible to queries: the committed state is consistent
    (raw / "b" / "new.csv").write_text("ts,p\n2024-02-01T00:00:00Z,7\n")
    ingest(raw, store=store, format=tiny_format)
    assert not orphan.exists() and stray.exists() and store.check() == []
    assert store.leftovers() == ["readings/system_id=a/year=2024/stray.parquet"]


def test_check_detects_a_missing_file(raw, tmp_path, tiny_format):
    store = mpvbench.open_store(tmp_path / "store")
    ingest(raw, store=store, format=tiny_format)
    victim = tmp_path / "store" / store.manifest["readings"][0]
    victim.unlink()
    assert any(p.startswith("missing file") for p in store.check())


def test_readings_filters(raw, tmp_path, tiny_format):
    store = mpvbench.open_store(tmp_path / "store")
    ingest(raw, store=store, format=tiny_format)
    assert set(store.readings(system_ids="b").system_id) == {"b"}
    window = store.readings(start="2024-01-01T00:00:10", end="2024-01-01T00:00:20")
    assert len(window) == 2  # a and b at 00:00:10; the end is exclusive
    assert list(store.readings(columns=["ts", "p_w"]).columns) == ["ts", "p_w"]


def test_query_command(raw, tmp_path, tiny_format):
    ingest(raw, store=tmp_path / "store", format=tiny_format)
    runner = CliRunner()
    base = ["query", "--store", str(tmp_path / "store")]
    sql = "SELECT system_id, count(*) AS n FROM readings GROUP BY 1 ORDER BY 1"
    res = runner.invoke(cli, [*base[:1], sql, *base[1:], "--format", "csv"])
    assert res.exit_code == 0 and res.stdout == "system_id,n\na,4\nb,1\n"
    res = runner.invoke(cli, [*base[:1], sql, *base[1:], "--format", "json"])
    assert json.loads(res.stdout) == [{"system_id": "a", "n": 4}, {"system_id": "b", "n": 1}]
    res = runner.invoke(cli, [*base[:1], "SELEC nonsense", *base[1:]])
    assert res.exit_code == 1 and res.stderr.startswith("Error: query failed")
    assert "Traceback" not in res.output


def test_query_without_a_store(tmp_path):
    res = CliRunner().invoke(cli, ["query", "SELECT 1", "--store", str(tmp_path / "none")])
    assert res.exit_code == 1 and "no store here" in res.stderr


def test_empty_views_have_the_table_schemas(tmp_path):
    store = mpvbench.open_store(tmp_path / "empty")
    assert list(store.readings().columns) == mpvbench._schema.READINGS.names
    assert store.systems().empty and store.check() == []


def _gen2_line(k: int, watts: float) -> str:
    return json.dumps(
        {
            "id": k,
            "src": "shellyplus1pm-aabbccddeeff",
            "result": {"id": 0, "apower": watts, "aenergy": {"total": 1000.0 + k}},
            "ts": 1717236000 + 10 * k,
        }
    )


def test_a_file_still_being_written_is_read_again_when_complete(tmp_path):
    """An unterminated last line is held back; the file is recorded as ``partial`` (not done
    under its sha256), so the next ingest reads it again and finds the held line."""
    raw = tmp_path / "raw" / "balcony"
    raw.mkdir(parents=True)
    log = raw / "switch.jsonl"
    complete = "\n".join(_gen2_line(k, 100.0 + k) for k in range(3)) + "\n"
    log.write_text(complete + _gen2_line(3, 103.0)[:40])  # the logger is mid-line
    store = mpvbench.open_store(tmp_path / "store")
    first = ingest(tmp_path / "raw", store=store, progress=False)
    (f,) = [f for f in first.files if f.path == "balcony/switch.jsonl"]
    assert f.status == "ingested" and f.rows_accepted == 3 and f.rows_held == 1
    assert "held back" in f.message
    assert store.ingests().set_index("path").loc[str(log.resolve()), "status"] == "partial"
    assert store.check() == []
    log.write_text(complete + _gen2_line(3, 103.0) + "\n")
    second = ingest(tmp_path / "raw", store=store, progress=False)
    (f,) = [f for f in second.files if f.path == "balcony/switch.jsonl"]
    assert (f.status, f.rows_accepted, f.rows_duplicate, f.rows_held) == ("ingested", 1, 3, 0)
    assert sorted(store.readings().p_w) == [100.0, 101.0, 102.0, 103.0]
    assert store.check() == []
    third = ingest(tmp_path / "raw", store=store, progress=False)
    assert {f.status for f in third.files} == {"already_ingested"}


def test_conflicts_of_several_systems_on_one_wide_line_are_all_kept(tmp_path):
    """A wide line holds several systems: each conflicting cell is its own quarantine row."""
    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "p_watt_a.csv").write_text(
        "time,1a,1b\n2024-06-01 12:00:00,100.0,200.0\n2024-06-01 12:15:00,110.0,210.0\n"
    )
    (raw / "p_watt_b.csv").write_text("time,1a,1b\n2024-06-01 12:00:00,101.0,201.0\n")
    store = mpvbench.open_store(tmp_path / "store")
    report = ingest(raw, store=store, progress=False)
    (b,) = [f for f in report.files if f.path == "p_watt_b.csv"]
    assert (b.rows_read, b.rows_accepted, b.rows_quarantined) == (2, 0, 2)
    q = store.quarantine()
    assert sorted(q.system_id) == ["1a", "1b"] and set(q.source_row) == {2}
    assert (q.raw == "2024-06-01 12:00:00,101.0,201.0").all()
    assert store.check() == []

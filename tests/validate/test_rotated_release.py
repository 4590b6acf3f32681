"""Ingest and validate agree on rows out of time order: a rotated release is valid data.

An MPVBench release has been published with the rows of ``p_watt_15min.csv`` rotated (2024-08
to 2024-12, then 2024-01 to 2024-07). Its rows are the same readings; the store keeps each file's
rows in time order, so the store passes its own schema (``ts_increasing_per_system_id``) and the
quality checks run. The fixture is the wide release that ``mpvbench sample`` writes, its rows
rotated at the middle day, beside the same files unrotated as the reference.
"""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest

import mpvbench
from mpvbench.ingest import ingest
from mpvbench.validate import validate_store
from tests.ingest.test_readers_common import settle

COLUMNS = ["system_id", "ts", "p_w", "temp_c", "interval_s"]


def _release(sample_raw, target, *, rotate: bool):
    """The sample's wide files under the release's names, rotated at the middle day."""
    out = target / "mpvbench"
    out.mkdir(parents=True)
    for md in (sample_raw / "mpvbench").glob("*.md"):
        shutil.copy(md, out / md.name)
    for name in ("p_watt", "t_celsius"):
        header, *rows = (sample_raw / "mpvbench" / f"{name}.csv").read_text().splitlines()
        cut = 7 * 96  # quarter-hours of seven days
        assert len(rows) > 2 * cut - 96  # the rotation is real: both parts hold days
        body = rows[cut:] + rows[:cut] if rotate else rows
        path = out / f"{name}_15min.csv"
        path.write_text("\n".join([header, *body]) + "\n")
        settle(path)
    return target


@pytest.fixture(scope="module")
def stores(sample_store, tmp_path_factory):
    _, _, raw = sample_store
    base = tmp_path_factory.mktemp("rotated")
    out = {}
    for rotate in (False, True):
        name = "rotated" if rotate else "straight"
        release = _release(raw, base / f"raw-{name}", rotate=rotate)
        store = mpvbench.open_store(base / f"store-{name}")
        report = ingest(release, store=store, progress=False)
        out[name] = (store, report)
    return out


def test_a_rotated_release_holds_the_same_readings_as_the_straight_one(stores):
    straight, _ = stores["straight"]
    rotated, report = stores["rotated"]
    a = straight.readings(columns=COLUMNS).sort_values(["system_id", "ts"], ignore_index=True)
    b = rotated.readings(columns=COLUMNS).sort_values(["system_id", "ts"], ignore_index=True)
    assert len(a) > 2_000 and set(a.system_id) == {"3a", "3b"}
    pd.testing.assert_frame_equal(a, b)
    # nothing quarantined for being out of order: only what the straight release rejects too
    assert len(rotated.quarantine()) == len(straight.quarantine())
    assert all(f.status == "ingested" for f in report.files), [f.message for f in report.files]


def test_a_rotated_release_passes_the_store_schema_and_is_checked(stores):
    """``validate`` passes the schema and runs the quality checks on the rotated store (before,
    it exited 1 on ``ts_increasing_per_system_id`` of every system and wrote no flag); the flags
    are those of the straight release."""
    flags = {}
    for name in ("straight", "rotated"):
        store, _ = stores[name]
        report = validate_store(store)
        assert report.ok, json.dumps(report.schema_errors, default=str)[:2000]
        f = store.table("flags")
        flags[name] = sorted(zip(f.system_id, f["check"], f.start, f.end))
    assert flags["rotated"] == flags["straight"]
    assert any(c == "outage" for _, c, _, _ in flags["rotated"])  # the sample's 3b outage


def test_rows_of_a_small_log_out_of_time_order_are_stored_in_order(tmp_path):
    """Three myStrom rows out of time order (issue 17's example): exit 0 and a store that passes
    its schema; the readings are those of the rows, by time."""
    raw = tmp_path / "raw" / "ms"
    raw.mkdir(parents=True)
    t0 = 1_714_557_600  # 2024-05-01T10:00:00Z
    rows = [(t0 + 120, 3.0), (t0, 1.0), (t0 + 60, 2.0)]
    log = raw / "log.jsonl"
    log.write_text("".join(json.dumps({"ts": t, "power": p}) + "\n" for t, p in rows))
    settle(log)
    store = mpvbench.open_store(tmp_path / "store")
    ingest(tmp_path / "raw", store=store, progress=False)
    r = store.readings()
    assert r.p_w.tolist() == [1.0, 2.0, 3.0] and r.source_row.tolist() == [2, 3, 1]
    assert store.check() == []
    report = validate_store(store)
    assert report.ok, report.schema_errors

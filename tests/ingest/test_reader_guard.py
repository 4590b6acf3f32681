"""The per-file guard and total parsing: whatever a reader meets, a row is rejected with its
reason or the file fails with its reason; the ingest goes on and never ends in a traceback.

The hostile values are those a fuzz campaign over ``mpvbench sample`` files found (issue 17):
a Shelly Gen1 ``unixtime`` of 10**20 (``OverflowError`` in the reader), a wide ``p_watt.csv``
time cell of two stamps run together (``AttributeError`` in the stamp parser), and epochs past
the range of nanosecond stamps (silently wrapped around to the 1700s).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.ingest._types import ReadContext
from mpvbench.ingest.readers._values import epoch_to_utc
from mpvbench.ingest.readers.mpvbench_release import read_mpvbench
from mpvbench.ingest.readers.shelly import read_shelly_gen1
from tests.ingest.test_readers_common import collect, settle, utc

MAC = "A8032AB12345"
T0 = 1_714_557_600  # 2024-05-01T10:00:00Z

SYSTEMS_TOML = f"""
[sites.home]
latitude_deg = 49.0
longitude_deg = 8.4
timezone = "Europe/Berlin"

[systems.g1]
site = "home"
device_ids = ["{MAC}"]
files = ["g1/*"]

[systems.ms]
site = "home"
files = ["ms/*"]
"""


def _gen1(unixtime, power: float, *, local=None) -> str:
    """A Gen1 ``/status`` line as docs/formats.md shows it (``meters[0].timestamp``: the local
    wall clock's epoch, two hours ahead of UTC in May in Germany)."""
    stamp = local if local is not None else int(unixtime) + 7200
    return (
        f'{{"mac": "{MAC}", "unixtime": {unixtime}, "temperature": 41.2, '
        f'"meters": [{{"power": {power}, "is_valid": true, "timestamp": {stamp}, '
        f'"total": 12345}}]}}'
    )


def _run(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_a_gen1_unixtime_of_10_to_the_20_is_one_rejected_row(tmp_path):
    """The line is quarantined with the field and the reason, its neighbours are readings, the
    ingest exits 0. (A unixtime after 2100 is no clock: rejected, not read from the local
    stamp, which the documented fallback keeps for clocks never set, before 2000.)"""
    raw = tmp_path / "raw"
    (raw / "g1").mkdir(parents=True)
    (raw / "systems.toml").write_text(SYSTEMS_TOML)
    lines = [_gen1(T0 + 60 * k, 300.0 + k) for k in range(5)]
    lines[2] = _gen1("100000000000000000000", 302.0, local=T0 + 7200 + 120)
    path = raw / "g1" / "status.jsonl"
    path.write_text("\n".join(lines) + "\n")
    settle(path)
    r, rej, n, _ = collect(read_shelly_gen1, path, ReadContext(system_id="g1", tz="UTC"))
    assert n == 5 and len(r) == 4 and rej.source_row.tolist() == [3]
    assert rej.reason.iloc[0] == "field 'unixtime': after 2100-01-01 (epoch out of range)"
    assert r.ts.tolist() == [
        utc("2024-05-01 10:00") + pd.Timedelta(minutes=k) for k in (0, 1, 3, 4)
    ]
    result = _run("ingest", str(raw), "--store", str(tmp_path / "store"))
    assert result.exit_code == 0, result.output
    store = mpvbench.open_store(tmp_path / "store")
    q = store.quarantine()
    assert q.source_row.tolist() == [3] and "epoch out of range" in q.reason.iloc[0]
    assert len(store.readings()) == 4


def test_a_gen1_local_stamp_past_2100_is_rejected_too(tmp_path):
    """Without a plausible unixtime (a clock never set reports 0) the local stamp is read; one
    after 2100 is a rejected row as well."""
    path = tmp_path / "status.jsonl"
    path.write_text(_gen1(0, 1.0, local=10**20) + "\n" + _gen1(0, 2.0, local=T0 + 7200) + "\n")
    settle(path)
    r, rej, n, _ = collect(read_shelly_gen1, path, ReadContext(system_id="g1", tz="Etc/GMT-2"))
    assert n == 2 and len(r) == 1 and r.ts.iloc[0] == utc("2024-05-01 10:00")
    assert rej.reason.tolist() == [
        "field 'meters[0].timestamp': after 2100-01-01 (epoch out of range)"
    ]


def test_a_wide_time_cell_of_two_stamps_run_together_is_one_rejected_row(tmp_path):
    """``1900-01-01T00:00:00Z2024-03-31 10:45:00``: pandas reads it as an aware time among naive
    ones (mixed results, an AttributeError before); it is not a time, the row is rejected per
    system, the other rows are read."""
    body = (
        "time,1a,1b\n"
        "2024-03-31 10:30:00,300.5,10\n"
        "1900-01-01T00:00:00Z2024-03-31 10:45:00,301.0,11\n"
        "2024-03-31 11:00:00,302.0,12\n"
    )
    path = tmp_path / "p_watt.csv"
    path.write_text(body)
    r, rej, n, _ = collect(read_mpvbench, path, ReadContext(tz="Etc/GMT-1"))
    assert n == 6 and len(r) == 4 and len(rej) == 2
    assert set(rej.source_row) == {3} and set(rej.system_id) == {"1a", "1b"}
    assert all("'1900-01-01T00:00:00Z2024-03-31 10:45:00' is not a time" in x for x in rej.reason)
    assert sorted(set(r.ts)) == [utc("2024-03-31 09:30"), utc("2024-03-31 10:00")]


def test_epochs_past_the_nanosecond_range_are_rejected_not_wrapped():
    """5e10 s (year 3554) and 1e16 us (2286) overflowed int64 nanoseconds and came back as
    stamps in 1800 and 1702; they are bad now. 2024 in s, ms and us still reads."""
    ts, bad = epoch_to_utc(np.array([5e10, 1e16, 9.3e9, 1.7e9, 1.7e12, 1.7e15]))
    assert bad.tolist() == [True, True, True, False, False, False]
    assert (ts[3:] == np.datetime64("2023-11-14T22:13:20", "ns")).all()


def test_an_epoch_past_the_range_in_a_mystrom_log_is_a_rejected_row(tmp_path):
    raw = tmp_path / "raw"
    (raw / "ms").mkdir(parents=True)
    (raw / "systems.toml").write_text(SYSTEMS_TOML)
    rows = [
        {"ts": T0, "power": 1.0},
        {"ts": 50_000_000_000, "power": 2.0},
        {"ts": T0 + 60, "power": 3.0},
    ]
    path = raw / "ms" / "log.jsonl"
    path.write_text("".join(json.dumps(x) + "\n" for x in rows))
    settle(path)
    result = _run("ingest", str(raw), "--store", str(tmp_path / "store"))
    assert result.exit_code == 0, result.output
    store = mpvbench.open_store(tmp_path / "store")
    assert store.readings().p_w.tolist() == [1.0, 3.0]
    (reason,) = store.quarantine().reason
    assert "'50000000000' is not a time" in reason, reason


def test_any_exception_of_a_reader_fails_its_file_only(tmp_path, monkeypatch):
    """The per-file guard: a reader that raises what no bad input is expected to raise (here a
    ZeroDivisionError, standing for a reader's bug) fails its own file with the reason; the
    other file is ingested and the run exits 1, as the README documents for a failed file."""
    from mpvbench.ingest import readers

    raw = tmp_path / "raw"
    (raw / "g1").mkdir(parents=True)
    (raw / "ms").mkdir()
    (raw / "systems.toml").write_text(SYSTEMS_TOML)
    g1 = raw / "g1" / "status.jsonl"
    g1.write_text("\n".join(_gen1(T0 + 60 * k, 300.0) for k in range(3)) + "\n")
    ms = raw / "ms" / "log.jsonl"
    ms.write_text(json.dumps({"ts": T0, "power": 1.0}) + "\n")
    settle(g1)
    settle(ms)

    def broken(path, ctx):
        yield from ()
        raise ZeroDivisionError("division by zero")

    monkeypatch.setitem(readers.READERS, "mystrom-json", broken)
    result = _run("ingest", str(raw), "--store", str(tmp_path / "store"))
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    assert "ZeroDivisionError: division by zero" in result.output
    store = mpvbench.open_store(tmp_path / "store")
    fates = dict(
        zip(
            store.ingests().path.str.rsplit("/", n=2).str[-2:].str.join("/"), store.ingests().status
        )
    )
    assert fates["ms/log.jsonl"] == "failed" and fates["g1/status.jsonl"] == "ok"
    assert len(store.readings()) == 3 and set(store.readings().system_id) == {"g1"}
    msg = store.ingests().set_index("status").loc["failed", "message"]
    assert msg.startswith("the reader failed on this file (ZeroDivisionError: division by zero)")

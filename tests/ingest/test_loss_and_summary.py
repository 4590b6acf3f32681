"""Nothing lost in silence: a file that loses rows says so, and every system ends with a line.

The exit-code rule (README, ``mpvbench ingest --help``): 0 when every data file was read, 1 when
a file failed or nothing was ingested, and with ``--strict`` also 1 when a file lost more than
``LOSS_WARN_SHARE`` (1 %) of its rows to quarantine or to duplicates of its own rows.
"""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.ingest._fates import LOSS_WARN_SHARE
from mpvbench.ingest.pipeline import ingest
from tests.ingest.test_readers_common import settle

SYSTEMS_TOML = """
[sites.home]
latitude_deg = 49.0
longitude_deg = 8.4
timezone = "Europe/Berlin"

[systems.a]
site = "home"
files = ["a/*"]

[systems.b]
site = "home"
files = ["b/*"]
"""
T0 = 1_717_236_000  # 2024-06-01T10:00:00Z


def _mystrom(n: int, bad: set[int]) -> str:
    """n myStrom ``/report`` lines (10 s apart) with a logger's stamp; lines ``bad`` (1-based)
    carry a power the logger wrote as text."""
    lines = []
    for i in range(1, n + 1):
        power = '"n/a"' if i in bad else f"{300 + i / 10:.1f}"
        lines.append(
            f'{{"ts": {T0 + 10 * i}, "power": {power}, "Ws": 300.0, "relay": true, '
            f'"temperature": 31.5}}'
        )
    return "\n".join(lines) + "\n"


@pytest.fixture
def half_lost(tmp_path):
    raw = tmp_path / "raw"
    (raw / "a").mkdir(parents=True)
    (raw / "systems.toml").write_text(SYSTEMS_TOML)
    (raw / "a" / "log.jsonl").write_text(_mystrom(100, set(range(2, 101, 2))))
    settle(raw / "a" / "log.jsonl")
    return raw


def _run(*args):
    return CliRunner().invoke(cli, ["ingest", *map(str, args), "--no-progress"])


def test_half_a_file_quarantined_is_named_with_its_reason_and_an_example(half_lost, tmp_path):
    result = _run(half_lost, "--store", tmp_path / "store")
    assert result.exit_code == 0, result.output  # the documented rule: a warning, not a failure
    warning = (
        "Warning: a/log.jsonl: lost 50 of 100 rows (50.0%) to quarantine and duplicates: "
        "50 field 'power' (e.g. line 2: "
        f'{{"ts": {T0 + 20}, "power": "n/a", "Ws": 300.0, "relay": true, "temperature": 31.5}})'
    )
    assert warning in result.stderr.splitlines()
    out = result.stdout.splitlines()
    (row,) = [ln for ln in out if ln.startswith("a/log.jsonl")]
    assert row.split()[-1] == "50.0%"  # the file table's "lost" column
    (a,) = [ln for ln in out if ln.split()[:1] == ["a"]]
    assert a.split() == ["a", "50", "50", "50", "50.0%"]
    (b,) = [ln for ln in out if ln.split()[:1] == ["b"]]
    assert b.split()[:5] == ["b", "0", "0", "0", "-"] and "no readings" in b
    assert "Warning: system b: no readings: no file was matched to it" in result.stderr
    assert out[-1] == (
        "ingested 50 readings of 1 system from 2 files; 1 file lost more than 1% of its rows, "
        "1 system without readings (see above)"
    )
    ingests = mpvbench.open_store(tmp_path / "store").ingests()
    message = ingests.set_index("format").loc["mystrom-json", "message"]
    assert message.startswith("lost 50 of 100 rows (50.0%) to quarantine and duplicates: 50 field")


def test_strict_fails_on_a_lossy_file(half_lost, tmp_path):
    result = _run(half_lost, "--store", tmp_path / "store", "--strict")
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines()[-1].endswith("(--strict)")
    # the store is written all the same: --strict judges the run, it does not undo it
    assert len(mpvbench.open_store(tmp_path / "store").readings()) == 50


def test_json_carries_the_loss_and_the_systems(half_lost, tmp_path):
    result = _run(half_lost, "--store", tmp_path / "store", "--json")
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    (f,) = [f for f in doc["files"] if f["path"] == "a/log.jsonl"]
    assert f["loss"]["rows"] == 50 and f["loss"]["share"] == 0.5
    assert f["loss"]["reasons"][0]["reason"] == "field 'power'"
    assert f["loss"]["reasons"][0]["line"] == 2
    assert doc["summary"]["files_lossy"] == 1
    systems = {s["system_id"]: s for s in doc["system_summaries"]}
    assert systems["a"]["readings"] == 50 and systems["a"]["share_rejected"] == 0.5
    assert systems["b"]["warning"].startswith("no readings")
    assert doc["outcome"].startswith("ingested 50 readings of 1 system")


def test_a_small_loss_is_no_warning(tmp_path):
    """One bad line in 200 (0.5 %, under LOSS_WARN_SHARE) is counted, not warned about."""
    raw = tmp_path / "raw" / "a"
    raw.mkdir(parents=True)
    (raw / "log.jsonl").write_text(_mystrom(200, {7}))
    report = ingest(tmp_path / "raw", store=tmp_path / "store", progress=False)
    (f,) = report.files
    assert 1 / 200 < LOSS_WARN_SHARE and f.rows_quarantined == 1
    assert f.loss is None and report.lossy == [] and report.exit_code(strict=True) == 0


def test_duplicates_of_another_file_are_no_loss_but_of_the_file_itself_are(tmp_path):
    """A second download overlapping the first repeats stored readings: no loss. A file that
    repeats its own lines loses them (their stamps say nothing new)."""
    raw = tmp_path / "raw" / "a"
    raw.mkdir(parents=True)
    (raw / "1.jsonl").write_text(_mystrom(100, set()))
    later = _mystrom(150, set()).splitlines()[50:]  # 50 of its 100 readings again
    (raw / "2.jsonl").write_text("\n".join(later) + "\n")
    doubled = _mystrom(10, set()).splitlines()
    (raw / "3.jsonl").write_text("\n".join(x for line in doubled for x in (line, line)) + "\n")
    report = ingest(tmp_path / "raw", store=tmp_path / "store", progress=False)
    files = {f.path: f for f in report.files}
    assert files["a/2.jsonl"].rows_duplicate == 50 and files["a/2.jsonl"].loss is None
    third = files["a/3.jsonl"]
    assert (third.rows_read, third.rows_duplicate) == (20, 20)
    (why,) = third.loss["reasons"]  # its first lines repeat 1.jsonl, its copies itself
    assert why["reason"] == "exact duplicate of an earlier line of this file"
    assert (why["rows"], why["line"]) == (10, 2)

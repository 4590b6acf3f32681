"""``mpvbench validate`` as a user meets it: exit codes, the table, JSON, errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from tests.validate.conftest import record_rewrite


def _run(*args):
    return CliRunner().invoke(cli, ["validate", *args], catch_exceptions=False)


@pytest.fixture
def store_copy(sample_store, tmp_path):
    """A copy of the sample store that a test may damage."""
    store, key, _ = sample_store
    dest = tmp_path / "store"
    shutil.copytree(store.path, dest)
    return mpvbench.open_store(dest), key


def test_help_has_an_example():
    result = CliRunner().invoke(cli, ["validate", "-h"])
    assert result.exit_code == 0
    assert "mpvbench validate --store" in result.output


def test_warnings_exit_zero_with_a_table(store_copy):
    store, _ = store_copy
    result = _run("--store", str(store.path))
    assert result.exit_code == 0, result.output
    assert "schemas: ok" in result.output
    assert "outage" in result.output and "written to the flags table" in result.output


def test_json_is_one_object_with_every_system_and_check(store_copy):
    store, key = store_copy
    result = _run("--store", str(store.path), "--json")
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    assert doc["ok"] is True and doc["written"] is True
    assert set(doc["systems"]) == set(key["systems"])
    entry = doc["systems"]["ka-shelly2"]["checks"]["outage"]
    assert entry["n_flagged"] > 0 and entry["periods"][0]["start"] <= entry["periods"][0]["end"]
    assert 0 < entry["share"] < 1 and entry["examples"]


def test_one_system(store_copy):
    store, _ = store_copy
    _run("--store", str(store.path))
    before = store.table("flags")
    result = _run("--store", str(store.path), "--system", "ka-mystrom", "--json")
    assert result.exit_code == 0
    assert list(json.loads(result.stdout)["systems"]) == ["ka-mystrom"]
    after = store.table("flags")
    # the other systems' flags are kept
    others = before[before.system_id != "ka-mystrom"]
    assert len(after[after.system_id != "ka-mystrom"]) == len(others)


def test_planted_schema_violation_exits_1_naming_table_column_rows(store_copy):
    """Two impossible powers and one impossible temperature written into a stored file."""
    store, _ = store_copy
    path = next(p for p in store.files("readings") if "ka-mystrom" in str(p))
    table = pq.read_table(path)
    p_w = table.column("p_w").to_numpy().copy()
    temp = table.column("temp_c").to_numpy(zero_copy_only=False).copy()
    p_w[[3, 7]] = 5e6
    temp[2] = 500.0
    table = table.set_column(table.schema.get_field_index("p_w"), "p_w", pa.array(p_w))
    i = table.schema.get_field_index("temp_c")
    table = table.set_column(i, table.schema.field(i), pa.array(temp))
    pq.write_table(table, path)
    record_rewrite(store, path)
    result = _run("--store", str(store.path))
    assert result.exit_code == 1
    rel = path.relative_to(store.path.resolve()).as_posix()
    assert (
        f"Error: table readings, column p_w: in_range(-10000.0, 10000.0) in {rel}; rows 3, 7"
        in result.stderr
    )
    assert "Error: table readings, column temp_c: in_range(-50.0, 120.0)" in result.stderr
    assert "rows 2: 500.0" in result.stderr
    assert "Traceback" not in result.output
    # the data-quality flags are not written over invalid tables
    assert "not written" in result.stdout


def test_a_file_with_a_wrong_column_type(store_copy):
    store, _ = store_copy
    path = store.files("systems")[0]
    table = pq.read_table(path)
    i = table.schema.get_field_index("tilt_deg")
    text = pa.array([str(v) for v in table.column("tilt_deg").to_pylist()])
    pq.write_table(table.set_column(i, "tilt_deg", text), path)
    record_rewrite(store, path)
    result = _run("--store", str(store.path), "--json")
    assert result.exit_code == 1
    errors = json.loads(result.stdout)["schema"]["errors"]
    assert [(e["table"], e["column"], e["values"]) for e in errors] == [
        ("systems", "tilt_deg", ["string"])
    ]


def test_bad_input_is_one_line(store_copy, tmp_path):
    store, _ = store_copy
    result = CliRunner().invoke(cli, ["validate", "--store", str(store.path), "--system", "nope"])
    assert result.exit_code == 1
    assert result.output.strip().startswith("Error: unknown system nope")
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[validate]\nstuck_minutes = 5\n")
    result = CliRunner().invoke(cli, ["validate", "--store", str(store.path), "--config", str(cfg)])
    assert result.exit_code == 1
    assert "unknown validate threshold 'stuck_minutes'" in result.output
    result = CliRunner().invoke(cli, ["validate", "--store", str(tmp_path / "none")])
    assert result.exit_code == 1 and result.output.startswith("Error: ")


def test_config_thresholds_change_the_findings(store_copy, tmp_path):
    """A per-system override in a systems.toml-style file: a stuck run needs 6 h now."""
    store, _ = store_copy
    cfg = tmp_path / "systems.toml"
    cfg.write_text("[systems.ka-mystrom.validate]\nstuck_min_duration_s = 21600\n")
    doc = json.loads(_run("--store", str(store.path), "--config", str(cfg), "--json").stdout)
    entry = doc["systems"]["ka-mystrom"]
    assert entry["checks"]["stuck"]["n_flagged"] == 0
    assert entry["thresholds"] == {"stuck_min_duration_s": 21600.0}
    doc = json.loads(_run("--store", str(store.path), "--json").stdout)
    assert doc["systems"]["ka-mystrom"]["checks"]["stuck"]["n_flagged"] > 0
    assert np.isclose(doc["thresholds"]["stuck_min_duration_s"], 1800.0)


def test_the_table_ends_with_a_line_per_system_a_user_can_trust(store_copy):
    """Times carry their zone, metadata findings are findings (no "100 % of readings"), and
    every system has its line; the meter wired the other way gets warnings with the hint."""
    store, key = store_copy
    out = _run("--store", str(store.path)).stdout
    assert "(times in UTC)" in out
    flagged = [x for x in out.splitlines() if x.startswith(("ka-shelly2 ", "pf-shelly1 "))]
    assert flagged and all(x.count(" UTC") == 2 for x in flagged if " .. " in x)
    for line in out.splitlines():
        if "orientation_mismatch" in line or "rating_mismatch" in line:
            assert "100.0%" not in line, line
    findings = out.split("metadata findings")[1].split("per system:")[0]
    assert "pf-tasmota: orientation_mismatch: production's shape fits" in findings
    assert "ka-mystrom: rating_mismatch: observed peak" in findings
    lines = out.split("per system:")[1].splitlines()
    for sid in key["systems"]:
        (line,) = [x for x in lines if x.startswith(f"{sid}: ")]
        assert "readings" in line and "rejected at ingest" in line and "in doubt" in line
    (counter,) = [x for x in lines if x.startswith("pf-tasmota: ")]
    assert "from power" in counter and "from the counter" in counter
    warnings = [x.strip() for x in lines if x.strip().startswith("WARNING ka-plusplug:")]
    assert any("no measured energy" in w and "inverted_sign" in w for w in warnings)
    assert any("set invert_power = true under [systems.ka-plusplug]" in w for w in warnings)
    doc = json.loads(_run("--store", str(store.path), "--json").stdout)
    summary = doc["systems"]["ka-plusplug"]["summary"]
    assert (
        summary["warnings"] and summary["readings"] == doc["systems"]["ka-plusplug"]["n_readings"]
    )

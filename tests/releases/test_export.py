"""``mpvbench export --datapackage``: a Frictionless data package that ``frictionless validate``
accepts, with fields, units and keys; the licence and citation of the release it came from."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.errors import StoreError
from mpvbench.ingest import ingest
from mpvbench.releases import export_datapackage

pytestmark = pytest.mark.shared


def _validate(package) -> dict:
    """Run the ``frictionless validate`` command line on a package; its JSON report."""
    res = subprocess.run(
        [sys.executable, "-m", "frictionless", "validate", "--json", str(package)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    return json.loads(res.stdout)


@pytest.fixture(scope="module")
def week_store(mpvbench_release, tmp_path_factory):
    """The first seven days of the release (a slice, so no longer the release's files)."""
    root = tmp_path_factory.mktemp("export")
    raw = root / "raw"
    raw.mkdir()
    for name in ("p_watt.csv", "t_celsius.csv"):
        lines = (mpvbench_release / name).read_text().splitlines(keepends=True)
        (raw / name).write_text("".join(lines[: 1 + 7 * 96]))
    for meta in mpvbench_release.glob("*.md"):
        (raw / meta.name).write_bytes(meta.read_bytes())
    assert ingest(raw, store=root / "store", progress=False).ok
    return mpvbench.open_store(root / "store")


def test_export_passes_frictionless_validate(week_store, tmp_path):
    target = export_datapackage(week_store, tmp_path / "pkg")
    report = _validate(target)
    assert report["valid"], json.dumps(report)[:2000]
    tasks = {t["name"]: t for t in report["tasks"]}
    assert set(tasks) == {"readings", "systems", "readings-parquet", "systems-parquet"}
    assert tasks["readings"]["stats"]["rows"] == 5 * 7 * 96
    assert tasks["systems"]["stats"]["rows"] == 5


def test_package_describes_fields_units_keys_and_the_fallback(week_store, tmp_path):
    pkg = json.loads(export_datapackage(week_store, tmp_path / "pkg").read_text())
    # the store has no profiles: the readings are exported, and the package says so
    assert pkg["mpvbench"]["data"] == "readings"
    assert "has no profiles" in pkg["description"]
    assert "match no known MPVBench release" in pkg["description"]  # a slice, not the release
    res = {r["name"]: r for r in pkg["resources"]}
    fields = {f["name"]: f for f in res["readings"]["schema"]["fields"]}
    assert fields["p_w"]["unit"] == "W" and fields["p_w"]["type"] == "number"
    assert fields["temp_c"]["unit"] == "degC" and fields["ts"]["type"] == "datetime"
    assert res["readings"]["schema"]["primaryKey"] == ["system_id", "ts"]
    assert res["readings"]["schema"]["foreignKeys"][0]["reference"]["resource"] == "systems"
    sys_fields = {f["name"]: f for f in res["systems"]["schema"]["fields"]}
    assert sys_fields["azimuth_deg"]["unit"] == "deg" and sys_fields["ac_power_w"]["unit"] == "W"
    # the CSV holds what the store holds
    csv = pd.read_csv(tmp_path / "pkg" / "readings.csv", float_precision="round_trip")
    store = week_store.sql("SELECT system_id, ts, p_w FROM readings ORDER BY system_id, ts")
    assert csv.ts.iloc[0] == "2023-08-03T23:00:00Z"
    assert (csv.p_w.to_numpy() == store.p_w.to_numpy()).all()
    parquet = pq.read_table(tmp_path / "pkg" / "readings.parquet").to_pandas()
    assert (parquet.p_w.to_numpy() == store.p_w.to_numpy()).all()


def test_validate_catches_a_broken_package(week_store, tmp_path):
    """The validation test is not blind: a non-numeric power value makes the package invalid."""
    target = export_datapackage(week_store, tmp_path / "pkg", parquet=False)
    csv = tmp_path / "pkg" / "readings.csv"
    lines = csv.read_text().splitlines(keepends=True)
    cells = lines[5].split(",")
    cells[2] = "not-a-number"
    lines[5] = ",".join(cells)
    csv.write_text("".join(lines))
    report = _validate(target)
    assert not report["valid"]
    errors = [e for t in report["tasks"] for e in t["errors"]]
    assert any(e["type"] == "type-error" and e["fieldName"] == "p_w" for e in errors)


@pytest.mark.slow
def test_export_of_the_release_carries_its_licence_and_citation(mpvbench_release, tmp_path):
    store = tmp_path / "store"
    ingest(mpvbench_release, store=store, progress=False)
    pkg = json.loads(export_datapackage(store, tmp_path / "pkg", parquet=False).read_text())
    assert pkg["mpvbench"]["release_id"] == "mpvbench-2024-08-01"
    assert pkg["licenses"][0]["name"] == "BSD-2-Clause"
    assert "commit b0ad68c" in pkg["citation"]
    assert "release mpvbench-2024-08-01" in pkg["description"]


def test_export_with_profiles(week_store, tmp_path):
    """With a profiles table, the profiles are exported (written here through the store's API)."""
    import shutil

    import pyarrow as pa

    from mpvbench import _schema

    shutil.copytree(week_store.path, tmp_path / "store")  # the module's store stays as it is
    week_store = mpvbench.open_store(tmp_path / "store")
    readings = week_store.sql("SELECT system_id, ts, p_w FROM readings ORDER BY 1, 2")
    table = pa.Table.from_pandas(
        readings.assign(
            e_wh=readings.p_w * 0.25,
            source="measured",
            coverage=1.0,
            fill_reason=None,
            profile_id="p1",
        ),
        schema=_schema.PROFILES,
        preserve_index=False,
    )
    export_datapackage(week_store, tmp_path / "pkg")  # before the profiles: readings
    with week_store.transaction() as tx:
        tx.replace("profiles", table)
        tx.commit()
    target = export_datapackage(week_store, tmp_path / "pkg")
    assert not (tmp_path / "pkg" / "readings.csv").exists()  # the earlier export's files went
    pkg = json.loads(target.read_text())
    assert pkg["mpvbench"]["data"] == "profiles" and "has no profiles" not in pkg["description"]
    names = [r["name"] for r in pkg["resources"]]
    assert names == ["profiles", "systems", "profiles-parquet", "systems-parquet"]
    fields = {f["name"]: f for f in pkg["resources"][0]["schema"]["fields"]}
    assert fields["e_wh"]["unit"] == "Wh" and fields["coverage"]["unit"] == "1"
    report = _validate(target)
    assert report["valid"], json.dumps(report)[:2000]
    rows = {t["name"]: t["stats"]["rows"] for t in report["tasks"]}
    assert rows["profiles"] == rows["profiles-parquet"] == len(readings)


def test_cli_export(week_store, tmp_path):
    res = CliRunner().invoke(
        cli, ["export", "--datapackage", str(tmp_path / "pkg"), "--store", str(week_store.path)]
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "pkg" / "datapackage.json").is_file()
    assert "no profiles in the store" in res.stderr
    with pytest.raises(StoreError, match="no store here"):
        export_datapackage(tmp_path / "none", tmp_path / "x")
    bad = CliRunner().invoke(
        cli, ["export", "--datapackage", str(tmp_path / "x"), "--store", str(tmp_path / "none")]
    )
    assert bad.exit_code == 1 and bad.stderr == f"Error: {tmp_path / 'none'}: no store here\n"
    helped = CliRunner().invoke(cli, ["export", "-h"])
    assert helped.exit_code == 0 and "mpvbench export --datapackage" in helped.output

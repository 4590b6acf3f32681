"""Damage is found and named: checksums recorded as files are written, ``mpvbench check``, the
cheap check every stage runs on open, and a store that is copied or moved.

Each test damages a copy of one store built by the real pipeline (sample -> ingest -> validate
-> profiles) the way a disk, a careless copy or a hand edit would, and runs the commands as a
user does (``CliRunner`` with ``catch_exceptions=False``: a traceback fails the test).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.ingest.pipeline import ingest
from mpvbench.profiles import build_profiles
from mpvbench.validate import validate_store

STUDY = """
name = "damage"
seed = 3
outputs = "metrics"
[base]
grid = "1-LV-rural1--2-sw"
start = "2016-03-30T00:00:00+02:00"
n_steps = 8
beta = 0.5
profile_source = "store"
strategy = "none"
"""


def _run(*args: str, cwd: Path | None = None):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def _error_line(result) -> str:
    """The one ``Error:`` line of a failed command (and no traceback)."""
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    errors = [line for line in result.output.splitlines() if line.startswith("Error: ")]
    assert errors, result.output
    return errors[0]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Raw files and a store after ingest, validate and profiles."""
    from mpvbench.sample import generate_sample

    base = tmp_path_factory.mktemp("damage")
    generate_sample(base / "raw", seed=5, days=7)
    store = base / "store"
    ingest(base / "raw", store=store, progress=False)
    validate_store(store)
    build_profiles(mpvbench.open_store(store))
    (base / "study.toml").write_text(STUDY, encoding="utf-8")
    return base


@pytest.fixture
def store(built, tmp_path) -> Path:
    copy = tmp_path / "store"
    shutil.copytree(built / "store", copy)
    return copy


def _manifest(store: Path) -> dict:
    return json.loads((store / "manifest.json").read_text(encoding="utf-8"))


def _first(store: Path, table: str) -> Path:
    return store / _manifest(store)[table][0]


def _flip_middle_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


# -- checksums ------------------------------------------------------------------------------------


def test_every_committed_file_has_its_size_and_sha256_computed_while_written(
    built, tmp_path, monkeypatch
):
    """The manifest's checksum of every file equals an independent sha256 of its bytes, and
    the transaction never had to read a file back to get it (its fallback is made to fail)."""
    import mpvbench.store._txn as txn

    def no_reading_back(path):
        raise AssertionError(f"{path} was read back to compute its checksum")

    monkeypatch.setattr(txn, "hash_file", no_reading_back)
    store = tmp_path / "store"
    # two worker processes: their files' digests travel back to the main process
    ingest(built / "raw", store=store, progress=False, workers=2, parallel_min_bytes=0)
    validate_store(store)
    build_profiles(mpvbench.open_store(store))
    manifest = _manifest(store)
    listed = [r for t in ("readings", "quarantine", "duplicates", "ingests") for r in manifest[t]]
    listed += manifest["flags"] + manifest["validations"] + manifest["profiles"]
    listed.append(manifest["systems"])
    assert len(listed) > 10 and set(listed) == set(manifest["files"])
    for rel in listed:
        data = (store / rel).read_bytes()
        assert manifest["files"][rel] == {
            "size_bytes": len(data),
            "sha256": hashlib.sha256(data).hexdigest(),
        }, rel


def test_check_names_each_damaged_or_missing_file_and_its_repair(store):
    result = _run("check", "--store", store)
    assert result.exit_code == 0 and result.output.strip().endswith("ok"), result.output
    readings = _first(store, "readings")
    _flip_middle_byte(readings)  # same size, same footer: only the checksum sees it
    profiles = _first(store, "profiles")
    profiles.unlink()
    result = _run("check", "--store", store)
    rel_r = readings.relative_to(store).as_posix()
    rel_p = profiles.relative_to(store).as_posix()
    assert result.exit_code == 1
    out = result.output
    assert f"damaged: {rel_r}: damaged: its sha256" in out
    assert "written by the ingest of" in out  # the raw files the readings came from
    assert "repair: ingest the raw files again into a new store" in out
    assert f"missing: {rel_p}: missing" in out
    assert f"repair: run `mpvbench profiles --store {store}`" in out
    assert f"Error: {store}/{rel_r}: damaged" in out
    doc = json.loads(_run("check", "--store", store, "--json").output.splitlines()[0])
    assert doc["ok"] is False
    kinds = {p["file"]: (p["kind"], p["table"]) for p in doc["problems"]}
    assert kinds == {rel_r: ("damaged", "readings"), rel_p: ("missing", "profiles")}
    assert all(p["repair"] for p in doc["problems"])


def test_a_store_written_before_checksums_gets_them_at_its_next_write(store):
    manifest = _manifest(store)
    n = len(manifest.pop("files"))
    (store / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    result = _run("check", "--store", store)
    assert result.exit_code == 0, result.output
    assert f"{n} without a recorded checksum" in result.output
    assert f"{n} files have no recorded checksum" in result.output
    validate_store(store)  # any write records them
    result = _run("check", "--store", store)
    assert result.exit_code == 0 and "0 without a recorded checksum" in result.output


# -- every stage checks on open ------------------------------------------------------------------


def test_every_stage_refuses_a_truncated_readings_file_naming_it(built, store):
    readings = _first(store, "readings")
    readings.write_bytes(readings.read_bytes()[:-100])
    rel = readings.relative_to(store).as_posix()
    study = built / "study.toml"
    for args in (
        ("ingest", built / "raw", "--store", store),
        ("validate", "--store", store),
        ("profiles", "--store", store),
        ("export", "--datapackage", store.parent / "pkg", "--store", store),
        ("diff", store, store),
        ("check", "--store", store),
    ):
        line = _error_line(_run(*args))
        assert f"{store}/{rel}" in line, (args, line)
        assert "ingest the raw files again into a new store" in line, (args, line)
    assert not (store.parent / "pkg").exists()
    del study


def test_a_flipped_byte_in_readings_fails_validate_and_then_profiles(store):
    """validate reads every file, so it checks every checksum: the damage is a schema error
    naming the file (not an OSError), the failed validation is recorded, and profiles refuses
    to build from a store whose last validation failed."""
    readings = _first(store, "readings")
    _flip_middle_byte(readings)
    result = _run("validate", "--store", store)
    line = _error_line(result)
    assert readings.relative_to(store).as_posix() in line and "is damaged" in line
    line = _error_line(_run("profiles", "--store", store))
    assert "the last validation" in line and "failed the schema of readings" in line
    assert "mpvbench validate" in line


def test_profiles_rewritten_as_strings_are_refused_then_rebuilt(built, store, tmp_path):
    """A profiles file rewritten in place with ``p_w`` as text: simulate and export name it
    instead of raising TypeError / ArrowInvalid, and profiles does not call it unchanged."""
    path = _first(store, "profiles")
    table = pq.read_table(path)
    i = table.schema.get_field_index("p_w")
    table = table.set_column(i, "p_w", pa.array([str(v) for v in table.column("p_w").to_pylist()]))
    pq.write_table(table, path)
    rel = path.relative_to(store).as_posix()
    out = tmp_path / "results"
    line = _error_line(_run("simulate", built / "study.toml", "--store", store, "--out", out))
    assert f"{store}/{rel}" in line and "mpvbench profiles" in line
    line = _error_line(_run("export", "--datapackage", tmp_path / "pkg", "--store", store))
    assert f"{store}/{rel}" in line
    result = _run("profiles", "--store", store)
    assert result.exit_code == 0, result.output
    assert "written" in result.output.splitlines()[-1]
    assert "unchanged" not in result.output.splitlines()[-1]
    assert mpvbench.open_store(store).check() == []
    result = _run("profiles", "--store", store)  # now it is the same build, row for row
    assert "unchanged" in result.output.splitlines()[-1]


def test_deleted_profile_files_are_an_error_line_in_simulate(built, store, tmp_path):
    for rel in _manifest(store)["profiles"]:
        (store / rel).unlink()
    result = _run("simulate", built / "study.toml", "--store", store, "--out", tmp_path / "r")
    line = _error_line(result)
    assert "missing" in line and "mpvbench profiles" in line


def test_report_names_a_truncated_metrics_file(built, store, tmp_path):
    out = tmp_path / "results"
    result = _run("simulate", built / "study.toml", "--store", store, "--out", out)
    assert result.exit_code == 0, result.output
    metrics = out / "metrics.parquet"
    metrics.write_bytes(metrics.read_bytes()[:200])
    line = _error_line(_run("report", out))
    assert f"{metrics}: damaged" in line and "mpvbench simulate" in line


# -- a store that moves --------------------------------------------------------------------------


def test_a_copied_store_reads_its_own_files_after_the_original_is_deleted(
    built, tmp_path, monkeypatch
):
    """Copy a store, delete the original, then use the copy's catalog from the duckdb module
    (as the duckdb command line would, from inside the store folder) and run every command."""
    original = tmp_path / "original"
    shutil.copytree(built / "store", original)
    expected = mpvbench.open_store(original).sql(
        "SELECT (SELECT count(*) FROM readings) AS r, (SELECT count(*) FROM profiles) AS p"
    )
    copy = tmp_path / "elsewhere" / "store"
    shutil.copytree(original, copy)
    shutil.rmtree(original)

    monkeypatch.chdir(copy)
    con = duckdb.connect("catalog.duckdb", read_only=True)
    try:
        for view in mpvbench.store.VIEWS:
            con.execute(f"SELECT count(*) FROM {view}").fetchone()
        got = con.execute(
            "SELECT (SELECT count(*) FROM readings), (SELECT count(*) FROM profiles)"
        ).fetchone()
        sql = " ".join(r[0] for r in con.execute("SELECT sql FROM duckdb_views()").fetchall())
    finally:
        con.close()
    assert got == (int(expected.r.iloc[0]), int(expected.p.iloc[0])) and got[0] > 0
    assert str(original) not in sql and str(tmp_path) not in sql
    monkeypatch.chdir(tmp_path)

    assert _run("check", "--store", copy).exit_code == 0
    result = _run("query", "SELECT count(*) AS n FROM readings", "--store", copy, "--format", "csv")
    assert result.output.splitlines()[1] == str(got[0])
    result = _run("ingest", built / "raw", "--store", copy)
    assert result.exit_code == 0 and "nothing new" in result.output
    assert _run("validate", "--store", copy).exit_code == 0
    result = _run("profiles", "--store", copy)
    assert result.exit_code == 0, result.output
    assert _run("export", "--datapackage", tmp_path / "pkg", "--store", copy).exit_code == 0
    assert _run("diff", copy, copy).exit_code == 0
    out = tmp_path / "results"
    result = _run("simulate", built / "study.toml", "--store", copy, "--out", out)
    assert result.exit_code == 0, result.output
    assert json.loads((out / "run.json").read_text())["store"]["path"] == str(copy.resolve())
    assert _run("report", out).exit_code == 0
    assert not os.path.exists(original)


def test_a_flipped_byte_in_profiles_is_named_by_simulate_and_export(built, store, tmp_path):
    """Profiles are small and read whole: simulate and export check their checksums too."""
    path = _first(store, "profiles")
    _flip_middle_byte(path)
    rel = path.relative_to(store).as_posix()
    result = _run("simulate", built / "study.toml", "--store", store, "--out", tmp_path / "r")
    line = _error_line(result)
    assert f"{store}/{rel}" in line and "sha256" in line and "mpvbench profiles" in line
    line = _error_line(_run("export", "--datapackage", tmp_path / "pkg", "--store", store))
    assert f"{store}/{rel}" in line and "sha256" in line

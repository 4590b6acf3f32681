"""``profiles`` refuses a store whose flags do not describe its readings: the last validation
failed its schema, or readings were ingested after it. A store never validated is built from
the readings alone, as before, and says so."""

from __future__ import annotations

import shutil

import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.errors import StoreError
from mpvbench.ingest import ingest
from mpvbench.profiles import build_profiles
from mpvbench.sample import generate_sample
from mpvbench.validate import validate_store


@pytest.fixture(scope="module")
def raws(tmp_path_factory):
    """A sample, and the same sample with one system's log cut in half and another left out."""
    base = tmp_path_factory.mktemp("validation-state")
    full = base / "full"
    generate_sample(full, seed=11, days=7)
    part = base / "part"
    shutil.copytree(full, part)
    shutil.rmtree(part / "ka-shelly2")
    log = part / "ka-mystrom" / "mystrom-log.csv"
    lines = log.read_text(encoding="utf-8").splitlines(keepends=True)
    log.write_text("".join(lines[: len(lines) // 2]), encoding="utf-8")
    return full, part


def _run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_readings_ingested_after_the_last_validation_are_refused(raws, tmp_path):
    full, part = raws
    store = mpvbench.open_store(tmp_path / "store")
    ingest(part, store=store, progress=False)
    validate_store(store)
    build_profiles(store)  # validated and unchanged since: fine
    ingest(full, store=store, progress=False)  # the rest of ka-mystrom's log, and ka-shelly2
    with pytest.raises(StoreError) as err:
        build_profiles(store)
    message = str(err.value)
    assert "ka-mystrom" in message and "changed after the last validation" in message
    assert "mpvbench validate" in message
    result = _run("profiles", "--store", store.path)
    assert result.exit_code == 1
    assert result.output.startswith("Error: ") and len(result.output.strip().splitlines()) == 1
    built = build_profiles(store, ignore_validation=True)  # on purpose: announced
    assert any("--ignore-validation" in n for n in built.notes)
    validate_store(store)
    assert build_profiles(store).written  # validated again: built, no note
    assert not any("--ignore-validation" in n for n in build_profiles(store).notes)


def test_a_system_never_validated_beside_validated_ones_is_refused(raws, tmp_path):
    full, part = raws
    store = mpvbench.open_store(tmp_path / "store")
    ingest(full, store=store, progress=False)
    validate_store(store, system_ids=["ka-mystrom"])
    with pytest.raises(StoreError, match="were never validated"):
        build_profiles(store)
    build_profiles(store, system_ids=["ka-mystrom"])  # the validated one alone is fine


def test_a_store_never_validated_is_built_with_a_note(raws, tmp_path):
    full, _ = raws
    store = mpvbench.open_store(tmp_path / "store")
    ingest(full, store=store, progress=False)
    build = build_profiles(store)
    assert build.written
    assert any("run `mpvbench validate` first" in n for n in build.notes)


def test_a_failed_validation_is_recorded_and_refused(raws, tmp_path):
    """A readings file whose rows fail the schema (out of time order, as a rotated release
    arrives): validate exits 1 and records the failed run; profiles then refuses."""
    import json

    import pyarrow.parquet as pq

    full, _ = raws
    store = mpvbench.open_store(tmp_path / "store")
    ingest(full, store=store, progress=False)
    validate_store(store)
    rel = store.manifest["readings"][0]
    table = pq.read_table(store.path / rel)
    pq.write_table(table.take(list(range(table.num_rows))[::-1]), store.path / rel)
    manifest = json.loads((store.path / "manifest.json").read_text())
    manifest.pop("files")  # as a store written before checksums: only the schema can tell
    (store.path / "manifest.json").write_text(json.dumps(manifest))
    report = validate_store(store)
    assert not report.ok
    runs = store.sql("SELECT validation_id, count(*) AS n FROM validations GROUP BY 1 ORDER BY 1")
    assert len(runs) == 2  # the failed run is recorded
    with pytest.raises(StoreError, match="failed the schema of readings"):
        build_profiles(store)

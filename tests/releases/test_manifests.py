"""Release manifests: the shipped copy, the 2024-08 checksums, lookup by reference, provenance match."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pyarrow as pa
import pytest

from mpvbench.errors import ConfigError
from mpvbench.releases import (
    RELEASES,
    Release,
    ReleaseFile,
    get_release,
    identify_release,
    load_releases,
    match_files,
    match_release,
    read_manifest,
    releases_table,
)
from tests.conftest import REPO

DATASETS = REPO / "datasets"
PACKAGED = REPO / "mpvbench" / "datasets"
RELEASES_MD = REPO.parent / "shared" / "datasets" / "RELEASES.md"


def test_package_ships_the_same_manifests_and_card():
    """``mpvbench/datasets`` is the package-data copy of ``datasets/``: they must not drift."""
    root = sorted(p.name for p in DATASETS.iterdir())
    assert sorted(p.name for p in PACKAGED.iterdir()) == root, "cp datasets/* mpvbench/datasets/"
    for name in root:
        assert (PACKAGED / name).read_bytes() == (DATASETS / name).read_bytes(), name
    assert "README.md" in root and len([n for n in root if n.endswith(".toml")]) == 7


def test_every_manifest_parses_and_ids_are_unique():
    releases = load_releases()
    assert [r.id for r in releases] == [
        "mpvbench-2024-08-01",
        "mpvbench-2024-09-02",
        "mpvbench-2024-09-24",
        "mpvbench-2024-11-13",
        "mpvbench-2024-12-20",
        "mpvbench-2025-01-02",
        "mpvbench-2025-11-09",
    ]
    for rel in releases:
        assert rel.id == f"mpvbench-{rel.date.isoformat()}"
        assert re.fullmatch(r"[0-9a-f]{40}", rel.commit)
        assert rel.citation and rel.commit[:7] in rel.citation
        assert read_manifest(DATASETS / f"{rel.id}.toml").to_dict() == rel.to_dict()
    first = releases[0]
    assert first.verified and first.licence == "BSD-2-Clause"
    assert not get_release("2025-11-09").verified


@pytest.mark.shared
def test_manifests_agree_with_releases_md():
    """Every size and sha256 in RELEASES.md, row by row ('?' = not recorded)."""
    if not RELEASES_MD.is_file():
        pytest.skip(f"{RELEASES_MD} absent (only beside the project checkout)")
    text = RELEASES_MD.read_text()
    for block in re.split(r"^## ", text, flags=re.M)[1:]:
        date, commit = re.match(r"(\S+) — commit ([0-9a-f]{40})", block).groups()
        rel = get_release(date)
        assert rel.commit == commit
        rows = re.findall(r"^\| (data/\S+) \| (\S+) \| (\S+) \|$", block, flags=re.M)
        assert [f.path for f in rel.files] == [r[0] for r in rows]
        for path, size, sha in rows:
            f = rel.file(path)
            assert f.size_bytes == (None if size == "?" else int(size)), path
            assert f.sha256 == (None if sha == "?" else sha), path


@pytest.mark.shared
def test_first_manifest_matches_the_shared_copy(mpvbench_release):
    rel = get_release("mpvbench-2024-08-01")
    for f in rel.files:
        data = (mpvbench_release.parent / f.path).read_bytes()
        assert len(data) == f.size_bytes and hashlib.sha256(data).hexdigest() == f.sha256


def test_get_release_by_id_date_commit_prefix_and_latest():
    assert get_release("b0ad68c").id == "mpvbench-2024-08-01"
    assert get_release("2024-09-24").commit.startswith("86be478")
    assert get_release("latest").id == "mpvbench-2025-11-09"
    assert get_release("deadbeef") is None
    with pytest.raises(ConfigError, match="empty"):
        get_release(" ")


def test_bad_manifest_names_file_and_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('id = "x"\ncommit = "abc1234"\nfiles = [{ path = "a.csv", sha256 = "XYZ" }]\n')
    with pytest.raises(ConfigError, match=r"bad.toml: files\[1\] \(a.csv\): sha256 must be"):
        read_manifest(bad)
    bad.write_text('id = "x"\nfiles = []\n')
    with pytest.raises(ConfigError, match="bad.toml: field 'commit' is missing"):
        read_manifest(bad)
    bad.write_text("id = ")
    with pytest.raises(ConfigError, match="bad.toml: not a valid TOML"):
        read_manifest(bad)


def test_completed_manifest_must_agree(tmp_path):
    rel = get_release("2024-12-20")
    other = tmp_path / "mpvbench-2024-12-20.toml"
    sha = "0" * 64
    other.write_text(
        f'id = "{rel.id}"\ncommit = "{rel.commit}"\n'
        f'files = [{{ path = "data/p_watt_5min.csv", size_bytes = 10, sha256 = "{sha}" }}]\n'
    )
    merged = {r.id: r for r in load_releases([other])}[rel.id]
    assert merged.file("data/p_watt_5min.csv") == ReleaseFile("data/p_watt_5min.csv", 10, sha)
    other.write_text(
        f'id = "{rel.id}"\ncommit = "{rel.commit}"\n'
        f'files = [{{ path = "data/p_watt_15min.csv", sha256 = "{sha}" }}]\n'
    )
    with pytest.raises(ConfigError, match="data/p_watt_15min.csv has sha256"):
        load_releases([other])


# -- provenance ---------------------------------------------------------------------------------
def _files_of(release_id: str, *, prefix: str = "") -> dict[str, str]:
    rel = get_release(release_id)
    return {prefix + Path(f.path).name: f.sha256 for f in rel.files if f.sha256}


def test_match_release_of_each_release_with_data_checksums():
    """Every release with a recorded data-file checksum is recognised from its files alone;
    2025-11-09 records only the metadata files, which every release shares: no match."""
    for rel in load_releases():
        files = _files_of(rel.id)
        m = identify_release(files)
        if not any(f.sha256 for f in rel.files if f.path.endswith(".csv")):
            assert rel.id == "mpvbench-2025-11-09" and m.release_id is None
            continue
        assert m.release_id == rel.id, m.reason
        assert m.complete == rel.verified
        assert {f.status for f in m.files.values()} == {"matched"}


def test_match_tolerates_foreign_files_but_not_modified_release_files():
    files = _files_of("2024-09-02", prefix="raw/")
    files["raw/systems.toml"] = "1" * 64
    m = identify_release(files)
    assert m.release_id == "mpvbench-2024-09-02"
    assert m.files["raw/systems.toml"].status == "unknown"
    assert match_files(files)["raw/systems.toml"] is None
    assert match_files(files)["raw/p_watt.csv"] == "mpvbench-2024-09-02"
    files["raw/t_celsius.csv"] = "2" * 64  # an edited copy of the release's file
    m = identify_release(files)
    assert m.release_id is None and "modified copies" in m.reason
    assert m.files["raw/t_celsius.csv"].status == "modified"


def test_match_is_none_for_metadata_only_and_for_mixed_releases():
    meta = {k: v for k, v in _files_of("2024-08-01").items() if k.endswith(".md")}
    m = identify_release(meta)
    assert m.release_id is None and "several releases" in m.reason
    mixed = {
        "p_watt.csv": get_release("2024-08-01").file("data/p_watt.csv").sha256,
        "t_celsius.csv": get_release("2024-09-02").file("data/t_celsius.csv").sha256,
    }
    assert identify_release(mixed).reason == "the files come from different releases"
    assert match_release({}) is None


def test_unverified_files_of_a_partly_known_release():
    files = _files_of("2024-12-20")
    files["p_watt_5min.csv"] = "3" * 64
    m = identify_release(files)
    assert m.release_id == "mpvbench-2024-12-20"
    assert m.files["p_watt_5min.csv"].status == "unverified"
    assert not m.complete


def test_releases_table_row():
    m = identify_release(_files_of("2024-08-01"))
    table = releases_table(m, ingest_id="ing-1")
    assert table.schema.equals(RELEASES)
    row = table.to_pylist()[0]
    assert row["release_id"] == "mpvbench-2024-08-01" and row["complete"]
    assert row["files_matched"] == 9 and row["files_in_release"] == 9
    assert row["commit"] == "b0ad68c254bb6115bc96cf61eabd15b04b5c3cfc"
    assert releases_table(identify_release({}), ingest_id="x").num_rows == 0
    assert isinstance(RELEASES, pa.Schema)


def test_custom_release_list():
    rel = Release(id="r", commit="abcdef0", files=(ReleaseFile("a.csv", 1, "a" * 64),))
    assert match_release({"x/a.csv": "a" * 64}, [rel]) == "r"


@pytest.mark.shared
def test_provenance_of_the_ingested_release(mpvbench_release, tmp_path):
    """The ingests table's sha256 of the 2024-08 release identify it: what the pipeline records."""
    import datetime as dt

    import mpvbench
    from mpvbench.ingest import ingest
    from mpvbench.releases import provenance

    ingest(mpvbench_release, store=tmp_path / "store", progress=False)
    rows = mpvbench.open_store(tmp_path / "store").sql(
        "SELECT path, sha256 FROM ingests WHERE status = 'ok'"
    )
    assert len(rows) == 9
    when = dt.datetime(2026, 1, 1, tzinfo=dt.timezone.utc)
    ids, table = provenance(zip(rows.path, rows.sha256), ingest_id="i1", recorded_at=when)
    assert set(ids.values()) == {"mpvbench-2024-08-01"}
    (row,) = table.to_pylist()
    assert row["complete"] and row["files_matched"] == 9 and row["recorded_at"] == when
    rel = get_release("mpvbench-2024-08-01")
    assert sorted(rows.sha256) == sorted(f.sha256 for f in rel.files)

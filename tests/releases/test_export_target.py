"""Export writes only what it owns, and provenance credits a release only for its own files.

``export --datapackage DIR`` goes into a new or empty folder, or one holding a package an
earlier export wrote (its marker file lists the files it wrote); anything else is refused
unless ``--force``; a symbolic link, a folder inside the store, or a path below a regular file
is refused; the package is written beside DIR and renamed into place.
"""

from __future__ import annotations

import hashlib
import json

import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.ingest import ingest
from mpvbench.profiles import build_profiles
from mpvbench.releases import export_datapackage, get_release, identify_release, provenance

MARKER = ".mpvbench-export.json"  # the marker an export leaves (mpvbench.releases._export)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from mpvbench.sample import generate_sample

    base = tmp_path_factory.mktemp("export-target")
    generate_sample(base / "raw", seed=2, days=7)
    ingest(base / "raw", store=base / "store", progress=False)
    store = mpvbench.open_store(base / "store")
    build_profiles(store)  # the package holds profiles.csv, not readings.csv
    return store


def _tree(root):
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _export(store, out, *extra):
    return CliRunner().invoke(
        cli,
        ["export", "--datapackage", str(out), "--store", str(store.path), *extra],
        catch_exceptions=False,
    )


def test_a_folder_of_the_users_own_files_is_refused_and_left_alone(store, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "profiles.csv").write_text("my own profiles\n")
    (out / "readings.csv").write_text("my own readings\n")
    result = _export(store, out)
    assert result.exit_code == 1
    assert result.stderr.startswith(f"Error: {out}: holds files this export did not write")
    assert "profiles.csv, readings.csv" in result.stderr and "--force" in result.stderr
    assert (out / "readings.csv").read_text() == "my own readings\n"
    assert sorted(p.name for p in out.iterdir()) == ["profiles.csv", "readings.csv"]
    assert not any(p.name.startswith(".mine") for p in tmp_path.iterdir())  # no temporary left
    # --force: the package's files are added (its profiles.csv replaces the user's, as
    # documented); the user's readings.csv is not touched
    result = _export(store, out, "--force")
    assert result.exit_code == 0, result.output
    assert (out / "readings.csv").read_text() == "my own readings\n"
    assert (out / "profiles.csv").read_text().startswith("system_id,ts,p_w")
    assert (out / "datapackage.json").is_file() and (out / MARKER).is_file()


def test_an_earlier_package_is_replaced_but_not_once_foreign_files_join_it(store, tmp_path):
    out = tmp_path / "pkg"
    assert _export(store, out).exit_code == 0
    first = json.loads((out / MARKER).read_text())
    assert sorted(first["files"]) == sorted(p.name for p in out.iterdir() if p.name != MARKER)
    assert _export(store, out).exit_code == 0  # its own package: replaced
    (out / "notes.txt").write_text("mine\n")
    result = _export(store, out)
    assert result.exit_code == 1 and "notes.txt" in result.stderr
    assert (out / "notes.txt").read_text() == "mine\n"


def test_an_empty_folder_is_used_and_the_package_is_renamed_into_place(store, tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert _export(store, out).exit_code == 0
    assert (out / "datapackage.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_a_failed_export_leaves_nothing_behind(store, tmp_path, monkeypatch):
    import mpvbench.releases._export as export

    def fail(store, out, parquet):
        (out / "profiles.csv").write_text("half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(export, "_write_package", fail)
    with pytest.raises(OSError):
        export_datapackage(store, tmp_path / "pkg")
    assert list(tmp_path.iterdir()) == []


def test_a_symlinked_target_the_store_and_a_path_below_a_file_are_refused(store, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    link = tmp_path / "link"
    link.symlink_to(elsewhere)
    before = _tree(store.path)
    for out, why in (
        (link, "is a symbolic link"),
        (store.path, "is inside the store"),
        (store.path / "readings" / "pkg", "is inside the store"),
    ):
        result = _export(store, out)
        assert result.exit_code == 1 and why in result.stderr, (out, result.output)
    assert list(elsewhere.iterdir()) == []
    assert _tree(store.path) == before
    file = tmp_path / "file.txt"
    file.write_text("x")
    result = _export(store, file / "pkg")
    assert result.exit_code == 1
    assert (
        result.stderr
        == f"Error: {file}: exists and is not a folder; cannot export into {file / 'pkg'}\n"
    )


# -- provenance: only files at the release's own paths are credited -------------------------------


def _release_files(prefix: str = "raw/") -> dict[str, str]:
    return {prefix + f.path.split("/")[-1]: f.sha256 for f in get_release("2024-08-01").files}


def _formats(files):
    return {p: "mpvbench" if p.endswith(".csv") else "mpvbench-metadata" for p in files}


def test_a_modified_copy_under_another_name_is_not_credited(mpvbench_release):
    data = bytearray((mpvbench_release / "p_watt.csv").read_bytes())
    data[len(data) // 2] ^= 0x01  # one byte
    fixed = hashlib.sha256(bytes(data)).hexdigest()
    for keep_original in (False, True):
        files = _release_files()
        if not keep_original:
            del files["raw/p_watt.csv"]
        files["raw/p_watt_fixed.csv"] = fixed
        ids, table = provenance(files, ingest_id="x", formats=_formats(files))
        assert ids["raw/p_watt_fixed.csv"] is None
        assert set(ids.values()) == {None}  # the release is not credited for the store
        assert table.num_rows == 0
        m = identify_release(files, formats=_formats(files))
        assert m.files["raw/p_watt_fixed.csv"].status == "foreign"
        assert "p_watt_fixed.csv" in m.reason


def test_a_renamed_exact_copy_is_not_credited_but_the_release_is(mpvbench_release):
    files = _release_files()
    files["raw/p_watt_copy.csv"] = files["raw/p_watt.csv"]
    m = identify_release(files, formats=_formats(files))
    assert m.release_id == "mpvbench-2024-08-01"
    assert m.files["raw/p_watt_copy.csv"].status == "renamed"
    ids, _ = provenance(files, ingest_id="x", formats=_formats(files))
    assert ids["raw/p_watt_copy.csv"] is None and ids["raw/p_watt.csv"] == "mpvbench-2024-08-01"


def test_identical_metadata_files_are_credited_each_under_its_own_name():
    files = _release_files()
    m = identify_release(files, formats=_formats(files))
    for name in ("01b", "02a", "02b"):  # three files with one sha256
        f = m.files[f"raw/{name}_mpv_metadata.md"]
        assert f.status == "matched" and f.release_path == f"data/{name}_mpv_metadata.md"


def test_user_data_beside_the_release_still_does_not_prevent_the_match():
    files = _release_files()
    files["raw/balcony/shelly.jsonl"] = "3" * 64
    formats = {**_formats(files), "raw/balcony/shelly.jsonl": "shelly-gen2"}
    assert identify_release(files, formats=formats).release_id == "mpvbench-2024-08-01"

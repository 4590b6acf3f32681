"""``download`` against a local HTTP server serving a copy of ../shared/datasets (never the internet).

The expected checksums are those of ../shared/datasets/RELEASES.md as recorded in the shipped
manifests; the files on disk after a download are hashed again here, independently of the code
under test.
"""

from __future__ import annotations

import hashlib
import json
import socket

import pytest
from click.testing import CliRunner

from mpvbench.cli import cli
from mpvbench.errors import ConfigError, DownloadError
from mpvbench.releases import download, get_release, read_manifest

pytestmark = pytest.mark.shared

P_WATT = "/mpvbench-2024-08/data/p_watt.csv"


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _no_sleep(_s: float) -> None:
    pass


def _assert_release_on_disk(out, release) -> None:
    for f in release.files:
        target = out / f.path
        assert target.stat().st_size == f.size_bytes, f.path
        assert _sha(target) == f.sha256, f.path
        assert not target.with_name(target.name + ".part").exists()


def test_clean_download_verifies_every_file(mirror, tmp_path):
    out = tmp_path / "out"
    report = download(out, release="2024-08-01", url=mirror.release_url, progress=False)
    release = get_release("2024-08-01")
    assert report.ok and report.release_id == "mpvbench-2024-08-01"
    assert [f.status for f in report.files] == ["downloaded"] * 9
    assert all(f.verified for f in report.files)
    _assert_release_on_disk(out, release)
    assert len(mirror.fetched()) == 9
    assert report.bytes_downloaded == sum(f.size_bytes for f in release.files)


def test_second_run_downloads_nothing(mirror, tmp_path):
    out = tmp_path / "out"
    download(out, release="b0ad68c", url=mirror.release_url, progress=False)
    n = len(mirror.fetched())
    again = download(out, release="mpvbench-2024-08-01", url=mirror.release_url, progress=False)
    assert len(mirror.fetched()) == n
    assert [f.status for f in again.files] == ["present"] * 9
    assert again.bytes_downloaded == 0


def test_dropped_connection_resumes_with_range(mirror, tmp_path):
    """The server cuts p_watt.csv after 1 MB twice; the third request (a Range) completes it."""
    mirror.behaviour.drop_after[P_WATT] = 1_000_000
    mirror.behaviour.drops_left[P_WATT] = 2
    waits: list[float] = []
    out = tmp_path / "out"
    report = download(
        out, release="2024-08-01", url=mirror.release_url, progress=False, sleep=waits.append
    )
    assert report.ok
    _assert_release_on_disk(out, get_release("2024-08-01"))
    ranges = [rng for path, rng in mirror.behaviour.requests if path == P_WATT]
    # the second request resumes at the bytes the first left behind; the third as well
    assert ranges == [None, "bytes=1000000-", "bytes=2000000-"]
    assert waits == [1.0, 2.0]  # exponential backoff from BACKOFF_S
    (p_watt,) = [f for f in report.files if f.path == "data/p_watt.csv"]
    assert p_watt.attempts == 3


def test_interrupted_process_resumes_from_part_file(mirror, tmp_path):
    """A ``.part`` left by a killed run is continued with a Range request, not fetched again."""
    out = tmp_path / "out"
    src = mirror.root / "mpvbench-2024-08" / "data" / "p_watt.csv"
    part = out / "data" / "p_watt.csv.part"
    part.parent.mkdir(parents=True)
    part.write_bytes(src.read_bytes()[:123_456])
    report = download(out, release="2024-08-01", url=mirror.release_url, progress=False)
    assert report.ok
    assert ("/mpvbench-2024-08/data/p_watt.csv", "bytes=123456-") in mirror.behaviour.requests
    (p_watt,) = [f for f in report.files if f.path == "data/p_watt.csv"]
    assert p_watt.resumed_from == 123_456
    _assert_release_on_disk(out, get_release("2024-08-01"))


def test_server_ignoring_range_restarts_the_file(mirror, tmp_path):
    mirror.behaviour.ignore_range = True
    mirror.behaviour.drop_after[P_WATT] = 500_000
    mirror.behaviour.drops_left[P_WATT] = 1
    out = tmp_path / "out"
    report = download(
        out, release="2024-08-01", url=mirror.release_url, progress=False, sleep=_no_sleep
    )
    assert report.ok
    _assert_release_on_disk(out, get_release("2024-08-01"))


def test_corrupted_bytes_are_detected_and_named(mirror, tmp_path):
    mirror.behaviour.corrupt.add("/mpvbench-2024-08/data/t_celsius.csv")
    out = tmp_path / "out"
    with pytest.raises(DownloadError) as err:
        download(out, release="2024-08-01", url=mirror.release_url, progress=False)
    message = str(err.value)
    assert "data/t_celsius.csv: checksum mismatch" in message
    assert "8db7e7d2d5ffe4c1541f7bb20fececea615c7a77121b3f3ab96b5d55c24d303b" in message
    assert "p_watt.csv" not in message
    assert not (out / "data" / "t_celsius.csv").exists()
    assert not (out / "data" / "t_celsius.csv.part").exists()  # the partial file is deleted
    # the other eight files are kept and verified
    statuses = {f.path: f.status for f in err.value.report.files}
    assert statuses.pop("data/t_celsius.csv") == "failed"
    assert set(statuses.values()) == {"downloaded"}
    # once the mirror is fixed, a second run fetches only the missing file
    mirror.behaviour.corrupt.clear()
    n = len(mirror.fetched())
    report = download(out, release="2024-08-01", url=mirror.release_url, progress=False)
    assert mirror.fetched()[n:] == ["/mpvbench-2024-08/data/t_celsius.csv"]
    _assert_release_on_disk(out, get_release("2024-08-01"))
    assert report.count("present") == 8


def test_present_file_with_other_content_is_fetched_again(mirror, tmp_path):
    out = tmp_path / "out"
    download(out, release="2024-08-01", url=mirror.release_url, progress=False)
    (out / "data" / "p_watt.csv").write_text("time,1a\n")
    report = download(out, release="2024-08-01", url=mirror.release_url, progress=False)
    assert {f.path for f in report.files if f.status == "downloaded"} == {"data/p_watt.csv"}
    _assert_release_on_disk(out, get_release("2024-08-01"))


def test_unknown_commit_needs_allow_unverified_and_writes_a_manifest(mirror, tmp_path):
    """An unknown commit: the file list of the newest release, 404s reported, checksums recorded."""
    commit = "0123456789abcdef0123456789abcdef01234567"
    with pytest.raises(ConfigError, match="--allow-unverified"):
        download(tmp_path / "x", release=commit, url=mirror.release_url, progress=False)
    out = tmp_path / "out"
    report = download(
        out, release=commit, url=mirror.release_url, allow_unverified=True, progress=False
    )
    statuses = {f.path: f.status for f in report.files}
    # the newest release's layout has *_15min/_5min files, which the 2024-08 copy does not hold
    assert statuses["data/p_watt_15min.csv"] == "missing"
    assert statuses["data/01a_mpv_metadata.md"] == "downloaded"
    written = read_manifest(report.manifest_written)
    assert report.manifest_written == out / "mpvbench-0123456789ab.toml"
    assert written.commit == commit
    on_disk = {f.path: f.sha256 for f in written.files}
    assert set(on_disk) == {p for p, s in statuses.items() if s == "downloaded"}
    for path, sha in on_disk.items():
        assert sha == _sha(out / path)
    # a second run checks against the manifest the first one wrote and fetches nothing
    n = len(mirror.fetched())
    again = download(
        out, release=commit, url=mirror.release_url, allow_unverified=True, progress=False
    )
    fetched = mirror.fetched()[n:]
    assert all(p.endswith(("_15min.csv", "_5min.csv")) for p in fetched)  # only the 404s again
    assert again.count("present") == len(on_disk)


def test_partly_verified_release_records_missing_checksums(mirror, tmp_path):
    """2024-12-20 lists its 5-minute files without checksums: fetched only when allowed."""
    with pytest.raises(ConfigError, match="p_watt_5min.csv"):
        download(tmp_path / "x", release="2024-12-20", url=mirror.release_url, progress=False)


def test_cli_download_and_errors(mirror, tmp_path):
    runner = CliRunner()
    out = tmp_path / "out"
    ok = runner.invoke(
        cli,
        ["download", str(out), "--release", "2024-08-01", "--url", mirror.release_url, "--json"],
    )
    assert ok.exit_code == 0, ok.output
    doc = json.loads(ok.stdout)
    assert doc["ok"] and len(doc["files"]) == 9
    mirror.behaviour.corrupt.add(P_WATT)
    (out / "data" / "p_watt.csv").unlink()
    bad = runner.invoke(
        cli, ["download", str(out), "--release", "2024-08-01", "--url", mirror.release_url]
    )
    assert bad.exit_code == 1
    last = bad.stderr.strip().splitlines()[-1]
    assert last.startswith(
        "Error: mpvbench-2024-08-01: 1 problem(s): data/p_watt.csv: checksum mismatch"
    )
    unknown = runner.invoke(cli, ["download", str(out), "--release", "nope"])
    assert unknown.exit_code == 1 and unknown.stderr.startswith("Error: release 'nope' is not")
    assert "Traceback" not in bad.output + unknown.output
    helped = runner.invoke(cli, ["download", "-h"])
    assert helped.exit_code == 0 and "mpvbench download mpvbench-data" in helped.output


def test_progress_bar_goes_to_stderr(mirror, tmp_path, capsys):
    report = download(tmp_path / "out", release="2024-08-01", url=mirror.release_url, progress=True)
    assert report.ok
    err = capsys.readouterr().err
    # tqdm counts the 5 438 704 bytes of the nine files
    assert "mpvbench-2024-08-01" in err and "5.44M/5.44M" in err


def test_bad_url_and_unreachable_server_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="needs an http://, https:// or file:// address"):
        download(tmp_path / "out", release="2024-08-01", url="mirror/{path}", progress=False)
    # a port nobody listens on: bound by the OS, then closed; the run's retries are shared, and
    # a host that never answered stops the run (the other files are not tried one by one)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    waits: list[float] = []
    with pytest.raises(DownloadError, match=rf"127.0.0.1:{port} cannot be reached") as err:
        download(
            tmp_path / "out",
            release="2024-08-01",
            url=f"http://127.0.0.1:{port}/{{path}}",
            retries=2,
            progress=False,
            sleep=waits.append,
        )
    assert waits == [1.0, 2.0]
    assert "nothing more was tried (9 files not fetched)" in str(err.value)


def test_file_url_mirror(tmp_path, mpvbench_release):
    """A mirror on disk (file://) works too: the shared copy itself, read in place."""
    base = mpvbench_release.parent.as_uri() + "/{path}"
    report = download(tmp_path / "out", release="2024-08-01", url=base, progress=False)
    assert report.ok and report.count("downloaded") == 9

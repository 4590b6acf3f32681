"""Downloads stay bounded and in their folder, against a local server that misbehaves.

The server (tests/releases/conftest.py) serves a copy of ../shared/datasets on 127.0.0.1; here
it sends endless bodies, ten times the file under a matching Content-Length, trailing bytes
without any Content-Length, a corrupted body once; a symbolic link waits at a ``.part`` name; or
nobody listens at all.
"""

from __future__ import annotations

import os
import socket

import pytest

from mpvbench.errors import DownloadError
from mpvbench.releases import download, get_release

pytestmark = pytest.mark.shared

P_WATT = "/mpvbench-2024-08/data/p_watt.csv"
T_CELSIUS = "/mpvbench-2024-08/data/t_celsius.csv"


def _no_sleep(_s: float) -> None:
    pass


@pytest.fixture
def largest_write(monkeypatch):
    """The largest size any file had when the client flushed it [bytes], per file name."""
    seen: dict[str, int] = {}
    fsync = os.fsync

    def spy(fd):
        path = os.readlink(f"/proc/self/fd/{fd}")
        seen[os.path.basename(path)] = max(
            seen.get(os.path.basename(path), 0), os.fstat(fd).st_size
        )
        return fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    return seen


def _p_watt_size() -> int:
    return next(
        f.size_bytes for f in get_release("2024-08-01").files if f.path == "data/p_watt.csv"
    )


@pytest.mark.parametrize("misbehaviour", ["endless", "no_length", "inflate"])
def test_a_file_never_grows_past_its_recorded_size(mirror, tmp_path, largest_write, misbehaviour):
    if misbehaviour == "inflate":
        mirror.behaviour.inflate[P_WATT] = 10  # ten times the file, Content-Length to match
    else:
        getattr(mirror.behaviour, misbehaviour).add(P_WATT)
    out = tmp_path / "out"
    with pytest.raises(DownloadError) as err:
        download(out, release="2024-08-01", url=mirror.release_url, progress=False, sleep=_no_sleep)
    size = _p_watt_size()
    message = str(err.value)
    assert f"more than the {size}" in message and "the manifest records" in message
    assert message.count("problem(s)") == 1 and "1 problem(s)" in message
    assert largest_write.get("p_watt.csv.part", 0) <= size
    if misbehaviour == "inflate":  # refused from the header: nothing written at all
        assert "p_watt.csv.part" not in largest_write
    assert not (out / "data" / "p_watt.csv").exists()
    assert not (out / "data" / "p_watt.csv.part").exists()
    statuses = {f.path: f.status for f in err.value.report.files}
    assert statuses.pop("data/p_watt.csv") == "failed"
    assert set(statuses.values()) == {"downloaded"}  # the other eight files are fine


def test_a_link_planted_at_the_part_name_is_not_followed(mirror, tmp_path):
    outside = tmp_path / "precious.txt"
    outside.write_text("the user's own file\n")
    out = tmp_path / "out"
    (out / "data").mkdir(parents=True)
    (out / "data" / "p_watt.csv.part").symlink_to(outside)
    report = download(out, release="2024-08-01", url=mirror.release_url, progress=False)
    assert report.ok
    assert outside.read_text() == "the user's own file\n"
    assert (out / "data" / "p_watt.csv").stat().st_size == _p_watt_size()
    assert not (out / "data" / "p_watt.csv").is_symlink()


def test_a_folder_linked_out_of_out_dir_is_refused(mirror, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "data").symlink_to(elsewhere)
    with pytest.raises(DownloadError, match="would be written outside"):
        download(out, release="2024-08-01", url=mirror.release_url, progress=False)
    assert list(elsewhere.iterdir()) == []


def test_a_checksum_mismatch_is_fetched_once_more(mirror, tmp_path):
    mirror.behaviour.corrupt_left[T_CELSIUS] = 1  # the first answer is damaged, the second not
    out = tmp_path / "out"
    report = download(out, release="2024-08-01", url=mirror.release_url, progress=False)
    assert report.ok
    assert mirror.fetched().count(T_CELSIUS) == 2
    assert mirror.fetched().count(P_WATT) == 1


def test_an_unreachable_host_fails_early_with_one_budget(tmp_path):
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    waits: list[float] = []
    with pytest.raises(DownloadError) as err:
        download(
            tmp_path / "out",
            release="2024-08-01",
            url=f"http://127.0.0.1:{port}/{{path}}",
            progress=False,
            sleep=waits.append,
        )
    # three attempts in all (two waits), not five per file for nine files
    assert waits == [1.0, 2.0]
    files = err.value.report.files
    assert sum(f.attempts for f in files) == 3
    assert [f.status for f in files] == ["failed"] * 9
    assert str(err.value).startswith(f"mpvbench-2024-08-01: 127.0.0.1:{port} cannot be reached")

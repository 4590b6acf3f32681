"""The store under attack: each test is a way the store once lost data, or hung, or showed a
traceback, tried as a careless user or a hostile input would.

The subprocess tests run the real command line (``python -m mpvbench``), because what is tested
is what a user meets: exit codes, one-line errors, and the state left behind by a killed process.
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

import mpvbench
from mpvbench.cli import cli
from mpvbench.errors import StoreError, StoreLockedError
from mpvbench.ingest.pipeline import ingest
from tests.store._compare import assert_same_store

PACKAGE = Path(mpvbench.__file__).parent


def _run(args, *, env=None, timeout=300, preexec_fn=None):
    full_env = dict(os.environ)
    full_env.pop("MPVBENCH_CRASH_AT", None)
    full_env.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "mpvbench", *args],
        env=full_env,
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=preexec_fn,
    )


def _tree(root: Path) -> dict[str, str]:
    """Every file under ``root`` with the sha256 of its bytes."""
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    from mpvbench.sample import generate_sample

    base = tmp_path_factory.mktemp("integrity")
    generate_sample(base / "raw", seed=5, days=7)
    return base / "raw"


@pytest.fixture(scope="module")
def filled(raw, tmp_path_factory):
    store = tmp_path_factory.mktemp("filled") / "store"
    ingest(raw, store=store, progress=False)
    return store


@pytest.fixture
def store(filled, tmp_path):
    copy = tmp_path / "store"
    shutil.copytree(filled, copy)
    return copy


# -- structure ---------------------------------------------------------------------------------
def _imports(folder: Path) -> dict[str, set[str]]:
    found = {}
    for path in folder.rglob("*.py"):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
                names.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
        found[path.relative_to(PACKAGE).as_posix()] = names
    return found


def test_store_does_not_import_ingest_and_ingest_uses_only_the_public_store():
    for path, names in _imports(PACKAGE / "store").items():
        assert not any(n.startswith("mpvbench.ingest") for n in names), path
    for path, names in _imports(PACKAGE / "ingest").items():
        private = [n for n in names if n.startswith("mpvbench.store._")]
        assert not private, (path, private)
    probe = "import sys, mpvbench.store; print([m for m in sys.modules if 'mpvbench.ingest' in m])"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_views_are_defined_in_one_place():
    """The store's views (a study's results folder has views of its own, in simulate/)."""
    defining = [
        p.relative_to(PACKAGE).as_posix()
        for p in PACKAGE.rglob("*.py")
        if ("CREATE OR REPLACE VIEW" in p.read_text() or "CREATE VIEW" in p.read_text())
        and p.relative_to(PACKAGE).parts[0] not in ("simulate", "report")
    ]
    assert defining == ["store/_views.py"]


# -- queries are read-only ---------------------------------------------------------------------
WRITES = [
    "COPY (SELECT 1 AS a) TO '{part}' (FORMAT parquet)",
    "COPY (SELECT 1 AS a) TO '{root}/manifest.json'",
    "COPY readings TO '{outside}/stolen.csv'",
    "ATTACH '{outside}/x.duckdb' AS x",
    "ATTACH ':memory:' AS m; CREATE TABLE m.t AS SELECT * FROM readings",
    "CREATE TABLE t AS SELECT * FROM readings",
    "CREATE OR REPLACE VIEW readings AS SELECT 1",
    "EXPORT DATABASE '{outside}/export'",
    "INSERT INTO readings SELECT * FROM readings",
    "SET enable_external_access = true",
    "INSTALL httpfs",
    "PRAGMA enable_profiling",
]
READS = [
    "SELECT * FROM read_csv('/etc/passwd')",
    "SELECT * FROM read_text('/etc/hostname')",
    "SELECT * FROM glob('/etc/*')",
    "SELECT * FROM read_parquet('{outside}/*.parquet')",
    "SELECT * FROM '{outside}/secret.csv'",
]


@pytest.mark.parametrize("statement", WRITES + READS)
def test_queries_cannot_write_or_read_outside(store, tmp_path, statement):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.csv").write_text("a,b\n1,2\n")
    s = mpvbench.open_store(store)
    part = store / s.manifest["readings"][0]
    query = statement.format(part=part, root=store, outside=outside)
    before = _tree(store)
    n = int(s.sql("SELECT count(*) AS n FROM readings").n.iloc[0])
    with pytest.raises(StoreError):
        s.sql(query)
    result = CliRunner().invoke(cli, ["query", query, "--store", str(store)])
    assert result.exit_code == 1 and result.output.startswith("Error: ")
    assert "Traceback" not in result.output
    assert _tree(store) == before
    assert sorted(p.name for p in outside.iterdir()) == ["secret.csv"]
    assert int(s.sql("SELECT count(*) AS n FROM readings").n.iloc[0]) == n
    assert s.check() == []


def test_queries_read_what_they_may(store, tmp_path):
    extra = tmp_path / "sites.csv"
    extra.write_text("system_id,owner\n3a,alice\n")
    s = mpvbench.open_store(store)
    assert len(s.sql("DESCRIBE readings")) == len(s.sql("SELECT * FROM readings LIMIT 0").columns)
    assert len(s.sql("SUMMARIZE systems"))
    assert len(s.sql("WITH x AS (SELECT 1 AS a) SELECT * FROM x")) == 1
    with pytest.raises(StoreError):
        s.sql(f"SELECT * FROM '{extra}'")
    allowed = mpvbench.open_store(store, allow_paths=[extra])
    joined = allowed.sql(
        f"SELECT r.system_id, owner, count(*) AS n FROM readings r JOIN '{extra}' USING "
        "(system_id) GROUP BY 1, 2"
    )
    assert list(joined.owner) == ["alice"] and int(joined.n.iloc[0]) > 0
    result = CliRunner().invoke(
        cli,
        ["query", f"SELECT * FROM '{extra}'", "--store", str(store), "--allow-path", str(extra)],
    )
    assert result.exit_code == 0 and "alice" in result.output


# -- never delete what the store did not write --------------------------------------------------
def test_a_missing_manifest_is_reported_never_wiped(store, raw):
    (store / "manifest.json").unlink()
    before = _tree(store)
    with pytest.raises(StoreError, match="manifest.json is missing"):
        ingest(raw, store=store, progress=False)
    result = _run(["ingest", str(raw), "--store", str(store), "--no-progress"])
    assert result.returncode == 1
    assert result.stderr.startswith("Error: ") and "Traceback" not in result.stderr
    assert "move this folder aside" in result.stderr
    assert _tree(store) == before
    assert "manifest.json is missing" in mpvbench.open_store(store).check()[0]


def test_a_foreign_folder_is_never_written(raw, tmp_path):
    folder = tmp_path / "mine"
    for rel in ("readings/2024.parquet", "systems/notes.txt", "readings/x/y.csv"):
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_text(f"my own {rel}")
    before = _tree(folder)
    result = _run(["ingest", str(raw), "--store", str(folder), "--no-progress"])
    assert result.returncode == 1 and "not a store at all" in result.stderr
    assert "Traceback" not in result.stderr
    assert _tree(folder) == before


@pytest.mark.parametrize(
    "content",
    [
        "{not json",
        "[1, 2]",
        '{"format_version": 1, "generation": "x"}',
        '{"format_version": 1, "generation": 1, "readings": "readings/a.parquet"}',
        '{"format_version": 1, "generation": 1, "readings": ["/etc/passwd"]}',
        '{"format_version": 1, "generation": 1, "readings": ["readings/../../x.parquet"]}',
    ],
)
def test_a_damaged_manifest_is_one_line(store, raw, content):
    (store / "manifest.json").write_text(content)
    before = _tree(store)
    for args in (["ingest", str(raw)], ["query", "SELECT 1"]):
        result = _run([*args, "--store", str(store)])
        assert result.returncode == 1, result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: ") and "manifest" in lines[0]
    assert _tree(store) == before


# -- a lock that holds ---------------------------------------------------------------------------
HOLD = """
import sys, time, mpvbench
store = mpvbench.open_store(sys.argv[1])
with store.transaction(purpose="ingest") as tx:
    print("holding", flush=True)
    time.sleep(60)
"""


def test_deleting_the_lock_file_does_not_break_the_lock(store, raw, tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(store)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "holding"
        (store / ".lock").unlink()
        waits = []
        with pytest.raises(StoreLockedError, match=f"process {holder.pid}|a writer"):
            ingest(raw, store=store, progress=False, lock_timeout=0.5, on_wait=waits.append)
        assert waits and "waiting up to 0.5 s" in waits[0]
        result = _run(["ingest", str(raw), "--store", str(store), "--lock-timeout", "0.5"])
        assert result.returncode == 1 and "is locked by" in result.stderr
        assert "waiting up to 0.5 s" in result.stderr and "Traceback" not in result.stderr
    finally:
        holder.kill()
        holder.wait()
    # the holder died: the kernel released its lock, and its journal is cleaned up
    report = ingest(raw, store=store, progress=False, lock_timeout=5)
    assert report.ok and mpvbench.open_store(store).check() == []
    assert not list((store / ".txn").glob("*.json"))


def test_a_lock_name_that_is_a_folder(store, raw):
    (store / ".lock").mkdir()
    result = _run(["ingest", str(raw), "--store", str(store)])
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and ".lock is a folder" in lines[0]


# -- bounded, never hanging, never a traceback -----------------------------------------------------
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs (POSIX)")
def test_fifos_devices_and_broken_links_are_skipped(raw, tmp_path):
    data = tmp_path / "raw"
    shutil.copytree(raw, data)
    os.mkfifo(data / "pipe.csv")
    (data / "zero.csv").symlink_to("/dev/zero")
    (data / "random.jsonl").symlink_to("/dev/urandom")
    (data / "dangling.csv").symlink_to(tmp_path / "nowhere.csv")
    (data / "loop1.csv").symlink_to(data / "loop2.csv")
    (data / "loop2.csv").symlink_to(data / "loop1.csv")
    (data / "folder-link").symlink_to(data / "pf-mystrom", target_is_directory=True)
    result = _run(
        ["ingest", str(data), "--store", str(tmp_path / "store"), "--json", "--no-progress"],
        timeout=240,
    )
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    fates = {f["path"]: (f["status"], f["message"]) for f in out["files"]}
    expected = {
        "pipe.csv": "FIFO",
        "zero.csv": "device",
        "random.jsonl": "device",
        "dangling.csv": "broken symbolic link",
        "loop1.csv": "loop",
        "loop2.csv": "loop",
        "folder-link": "not followed",
    }
    for name, reason in expected.items():
        status, message = fates[name]
        assert status == "skipped" and reason in message, (name, fates[name])
    assert out["summary"]["files_ingested"] >= 8


def test_every_file_has_a_fate(raw, tmp_path):
    data = tmp_path / "raw"
    shutil.copytree(raw, data)
    (data / ".hidden.csv").write_text("ts,p\n")
    (data / ".git").mkdir()
    (data / ".git" / "config").write_text("[core]\n")
    (data / "photo.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    (data / "notes.md").write_text("# my notes\n")
    (data / "mystery.csv").write_text("when;what\nyesterday;sunny\n")
    (data / "blob.bin").write_bytes(bytes(range(256)) * 4)
    result = _run(["ingest", str(data), "--store", str(tmp_path / "store"), "--json"])
    out = json.loads(result.stdout)
    on_disk = set()
    for p in data.rglob("*"):
        rel = p.relative_to(data)
        if any(part.startswith(".") for part in rel.parts):
            on_disk.add(
                next(
                    Path(*rel.parts[: i + 1]).as_posix()
                    for i, part in enumerate(rel.parts)
                    if part.startswith(".")
                )
            )
        elif p.is_file():
            on_disk.add(rel.as_posix())
    fates = {f["path"]: f for f in out["files"]}
    assert set(fates) == on_disk  # every file (or hidden folder) is named
    assert all(
        f["status"] in ("ingested", "already_ingested", "failed", "skipped") for f in out["files"]
    )
    assert all(f["message"] for f in out["files"] if f["status"] in ("failed", "skipped"))
    assert fates["photo.png"]["status"] == "skipped" and fates["notes.md"]["status"] == "skipped"
    assert fates[".git"]["status"] == "skipped" and fates[".hidden.csv"]["status"] == "skipped"
    # looks like data, cannot be read: failed, named, and the exit code says so
    assert fates["mystery.csv"]["status"] == "failed"
    assert fates["blob.bin"]["status"] == "failed"
    assert result.returncode == 1
    assert "Error: mystery.csv: not a supported format" in result.stderr
    recorded = mpvbench.open_store(tmp_path / "store").sql(
        "SELECT status, count(*) AS n FROM ingests GROUP BY 1"
    )
    counts = dict(zip(recorded.status, recorded.n))
    assert counts["failed"] == 2 and counts["skipped"] >= 3
    # a second run records the skipped files again only if they changed
    again = _run(["ingest", str(data), "--store", str(tmp_path / "store"), "--json"])
    again_counts = mpvbench.open_store(tmp_path / "store").sql(
        "SELECT status, count(*) AS n FROM ingests GROUP BY 1"
    )
    assert dict(zip(again_counts.status, again_counts.n))["skipped"] == counts["skipped"]
    assert again.returncode == 1


def test_nothing_to_read_exits_non_zero(tmp_path):
    empty = tmp_path / "raw"
    empty.mkdir()
    (empty / "README.md").write_text("nothing here\n")
    result = _run(["ingest", str(empty), "--store", str(tmp_path / "store")])
    assert result.returncode == 1 and "no data was ingested" in result.stderr


def _fsize_limit(nbytes):
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

    return limit


@pytest.mark.slow
def test_a_full_disk_leaves_the_store_as_it_was(tmp_path):
    from mpvbench.sample import generate_sample

    raw = tmp_path / "raw"
    generate_sample(raw, seed=5, days=21)  # three weeks: ka-mystrom's readings exceed 512 kB
    first = tmp_path / "first"
    shutil.copytree(raw, first, ignore=shutil.ignore_patterns("ka-mystrom"))
    store = tmp_path / "store"
    assert _run(["ingest", str(first), "--store", str(store)]).returncode == 0
    before = tmp_path / "before"
    shutil.copytree(store, before)
    # the ka-mystrom log is new: its readings (0.78 MB of Parquet) exceed a 512 kB file size
    # limit (as `ulimit -f 512`), which the catalog (270 kB) and the manifest stay under
    result = _run(
        ["ingest", str(raw), "--store", str(store), "--no-progress"],
        preexec_fn=_fsize_limit(512 * 1024),
    )
    assert result.returncode == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ")
    assert "cannot write to the store" in lines[0] and "File too large" in lines[0]
    assert "mystrom-log" not in lines[0]  # the raw file is not blamed for the store's error
    assert mpvbench.open_store(store).check() == []
    assert_same_store(store, before)
    assert _run(["ingest", str(raw), "--store", str(store)]).returncode == 0
    assert mpvbench.open_store(store).check() == []


@pytest.mark.slow
def test_a_dead_worker_loses_nothing(raw, filled, tmp_path):
    script = (
        "import sys; from mpvbench.ingest import ingest\n"
        "if __name__ == '__main__':\n"
        "    r = ingest(sys.argv[1], store=sys.argv[2], workers=2, parallel_min_bytes=0,"
        " progress=False)\n"
        "    print(sum(f.status == 'failed' for f in r.files))\n"
    )
    env = dict(os.environ, MPVBENCH_KILL_WORKER="shelly-gen2")
    out = subprocess.run(
        [sys.executable, "-c", script, str(raw), str(tmp_path / "store")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "0" and "Traceback" not in out.stderr
    assert "a worker process died" in out.stderr
    assert mpvbench.open_store(tmp_path / "store").check() == []
    assert_same_store(tmp_path / "store", filled)


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads the process table from /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_exit_with_the_main_process(raw, tmp_path, sig):
    script = (
        "import sys; from mpvbench.ingest import ingest\n"
        "if __name__ == '__main__':\n"
        "    ingest(sys.argv[1], store=sys.argv[2], workers=2, parallel_min_bytes=0,"
        " progress=False)\n"
    )
    main = subprocess.Popen([sys.executable, "-c", script, str(raw), str(tmp_path / "store")])
    try:
        deadline = time.monotonic() + 60
        workers: list[int] = []
        while time.monotonic() < deadline and len(workers) < 2 and main.poll() is None:
            workers = [c for c in _children(main.pid) if _alive(c)]
            time.sleep(0.05)
        if main.poll() is not None:
            pytest.skip("the ingest finished before its workers could be seen")
        os.kill(main.pid, sig)
        main.wait(timeout=30)
        deadline = time.monotonic() + 30  # a liveness bound, not a timing claim
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers)
    finally:
        if main.poll() is None:
            main.kill()
    report = ingest(raw, store=tmp_path / "store", progress=False)
    assert report.ok and mpvbench.open_store(tmp_path / "store").check() == []


def test_exact_duplicates_are_compared_by_value(tmp_path, monkeypatch):
    """With every value fingerprint equal (the worst collision), readings that differ are still
    conflicts, and readings that are equal are still exact duplicates."""
    from mpvbench.ingest import pipeline

    monkeypatch.setattr(
        pipeline,
        "_value_hash",
        lambda cols: pipeline.np.zeros(len(cols["p_w"]), dtype=pipeline.np.uint64),
    )
    raw = tmp_path / "raw" / "s1"
    raw.mkdir(parents=True)
    (raw.parent / "systems.toml").write_text(
        '[systems.s1]\nformat = "generic-csv"\nfiles = ["s1/*.csv"]\n'
        '[systems.s1.csv]\nts = "time"\np_w = "power"\n'
    )
    (raw / "a.csv").write_text(
        "time,power\n2024-06-01T10:00:00Z,100\n2024-06-01T10:00:00Z,100\n"
        "2024-06-01T10:00:10Z,200\n2024-06-01T10:00:10Z,201\n"
    )
    store = tmp_path / "store"
    report = ingest(tmp_path / "raw", store=store, progress=False)
    (f,) = [f for f in report.files if f.path == "s1/a.csv"]
    assert (f.rows_accepted, f.rows_duplicate, f.rows_quarantined) == (2, 1, 1), f
    (raw / "b.csv").write_text("time,power\n2024-06-01T10:00:00Z,100\n2024-06-01T10:00:10Z,5\n")
    report = ingest(tmp_path / "raw", store=store, progress=False)
    (f,) = [f for f in report.files if f.path == "s1/b.csv"]
    assert (f.rows_accepted, f.rows_duplicate, f.rows_quarantined) == (0, 1, 1), f
    s = mpvbench.open_store(store)
    assert s.check() == []
    assert sorted(s.readings().p_w) == [100.0, 200.0]
    assert s.quarantine().reason.str.startswith("conflicting reading").all()


def test_open_store_takes_only_its_own_keywords(tmp_path):
    with pytest.raises(TypeError, match="open_store"):
        mpvbench.open_store(tmp_path, allow=[1])  # type: ignore[call-arg]
    assert mpvbench.open_store(tmp_path).path == tmp_path


def test_a_store_written_before_a_column_was_added_still_reads(store):
    """Files of an earlier version lack later columns (``ingests.rows_skipped``): null there."""
    import pyarrow.parquet as pq

    s = mpvbench.open_store(store)
    for path in s.files("ingests"):
        table = pq.read_table(path)
        pq.write_table(table.drop_columns(["rows_skipped"]), path)
    fresh = mpvbench.open_store(store)
    ingests = fresh.ingests()
    assert ingests.rows_skipped.isna().all() and len(ingests) > 1
    assert len(fresh.readings()) > 0

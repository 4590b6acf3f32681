"""Crash consistency: an ingest killed with SIGKILL at many points, then run again.

The store's write path calls ``mpvbench._faults.checkpoint`` between every step that changes a
file; ``MPVBENCH_CRASH_AT=N`` makes the N-th checkpoint SIGKILL the process. After each crash the
store must pass its consistency checks and hold what it held before the ingest; running the
ingest again must give a store with the same rows as one ingested without interruption.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys

import pytest

import mpvbench
from tests.store._compare import assert_same_store, snapshot

pytestmark = pytest.mark.slow

N_POINTS = 24


def _ingest(raw, store, crash_at=None):
    env = dict(os.environ)
    env.pop("MPVBENCH_CRASH_AT", None)
    if crash_at is not None:
        env["MPVBENCH_CRASH_AT"] = str(crash_at)
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "mpvbench",
            "ingest",
            str(raw),
            "--store",
            str(store),
            "--no-progress",
            "--json",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def crash_setup(tmp_path_factory):
    from mpvbench.sample import generate_sample

    base = tmp_path_factory.mktemp("crash")
    raw = base / "raw"
    generate_sample(raw, seed=3, days=7)
    reference = base / "reference"
    assert _ingest(raw, reference).returncode in (0, 1)
    listing = _ingest(raw, base / "listing", crash_at="list")
    points = [line for line in listing.stderr.splitlines() if line.startswith("checkpoint ")]
    return {"raw": raw, "reference": reference, "n": len(points)}


def _point(setup, k):
    n = setup["n"]
    assert n >= N_POINTS, f"only {n} checkpoints: the test needs {N_POINTS} distinct crash points"
    return 1 + round(k * (n - 1) / (N_POINTS - 1))


@pytest.mark.parametrize("k", range(N_POINTS))
def test_crash_on_an_empty_store_then_rerun(crash_setup, tmp_path, k):
    point = _point(crash_setup, k)
    store = tmp_path / "store"
    crashed = _ingest(crash_setup["raw"], store, crash_at=point)
    assert crashed.returncode == -signal.SIGKILL, crashed.stderr[-2000:]
    assert mpvbench.open_store(store).check() == []
    if not snapshot(store)["ingests"].empty:  # killed after the commit: the store is as after
        assert_same_store(store, crash_setup["reference"])
    else:  # killed before the commit: as before, nothing visible
        assert snapshot(store)["readings"].empty
    rerun = _ingest(crash_setup["raw"], store)
    assert rerun.returncode in (0, 1), rerun.stderr[-2000:]
    assert mpvbench.open_store(store).check() == []
    assert_same_store(store, crash_setup["reference"])


@pytest.mark.parametrize("k", range(1, N_POINTS, 4))
def test_crash_on_a_filled_store_keeps_it_as_before(crash_setup, tmp_path, k):
    from mpvbench.ingest.pipeline import ingest

    raw = tmp_path / "raw"
    shutil.copytree(crash_setup["raw"], raw)
    reference = tmp_path / "reference"
    ingest(raw, store=reference, progress=False)
    # the state "before": the store holds the first half of the files (hidden files are skipped)
    files = sorted(p for p in raw.rglob("*") if p.is_file() and p.name != "systems.toml")
    later = files[len(files) // 2 :]
    for p in later:
        p.rename(p.with_name("." + p.name))
    store, before = tmp_path / "store", tmp_path / "before"
    ingest(raw, store=store, progress=False)
    for p in later:
        p.with_name("." + p.name).rename(p)
    shutil.copytree(store, before)
    crashed = _ingest(raw, store, crash_at=_point(crash_setup, k))
    if crashed.returncode == -signal.SIGKILL:
        assert mpvbench.open_store(store).check() == []
        generation = mpvbench.open_store(store).manifest["generation"]
        if generation == mpvbench.open_store(before).manifest["generation"]:
            assert_same_store(store, before)  # killed before the commit: as before
        else:  # killed after the manifest's rename, during the clean-up: as after
            assert_same_store(store, reference)
    assert _ingest(raw, store).returncode in (0, 1)
    assert mpvbench.open_store(store).check() == []
    assert_same_store(store, reference)

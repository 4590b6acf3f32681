"""Random sequences of ingests, kills, concurrent ingests with the lock file deleted, and hostile
queries: the store always equals the union of the ingests that completed, and ``check()`` agrees.

The raw files belong to different systems, so the readings each contributes do not depend on the
order of the ingests; a reference store of all of them gives each file's expected readings.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import mpvbench
from mpvbench.errors import StoreError
from mpvbench.ingest.pipeline import ingest

pytestmark = pytest.mark.slow

FILES = [
    "pf-shelly1/shelly-gen1-status.jsonl",
    "ka-shelly2/shelly-gen2-switch.jsonl",
    "ka-ha/history.csv",
    "pf-tasmota/tasmota-mqtt.log",
]


def _cmd(raw, store):
    return [sys.executable, "-m", "mpvbench", "ingest", str(raw), "--store", str(store)]


def _env(crash_at=None):
    env = dict(os.environ)
    env.pop("MPVBENCH_CRASH_AT", None)
    if crash_at is not None:
        env["MPVBENCH_CRASH_AT"] = str(crash_at)
    return env


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    from mpvbench.sample import generate_sample

    base = tmp_path_factory.mktemp("sequences")
    generate_sample(base / "sample", seed=11, days=7)
    reference = base / "reference"
    everything = base / "everything"
    for rel in [*FILES, "systems.toml"]:
        (everything / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(base / "sample" / rel, everything / rel)
    ingest(everything, store=reference, progress=False)
    counts = mpvbench.open_store(reference).sql(
        "SELECT regexp_replace(source_file, '.*/everything/', '') AS f, count(*) AS n "
        "FROM readings GROUP BY 1"
    )
    expected = dict(zip(counts.f, counts.n))
    assert set(expected) == set(FILES)
    return {"base": base, "expected": expected}


def _raw(pool, tmp_path, name, subset):
    raw = tmp_path / name
    for rel in [*subset, "systems.toml"]:
        (raw / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(pool["base"] / "everything" / rel, raw / rel)
    return raw


def _state(store):
    s = mpvbench.open_store(store)
    if not s.exists:
        return {}
    df = s.sql(
        "SELECT regexp_replace(source_file, '.*/raw-[0-9]+b?/', '') AS f, count(*) AS n "
        "FROM readings GROUP BY 1"
    )
    return dict(zip(df.f, df.n))


subsets = st.sets(st.sampled_from(FILES), min_size=1, max_size=2).map(sorted)
ops = st.one_of(
    st.tuples(st.just("ingest"), subsets, st.none()),
    st.tuples(st.just("ingest"), subsets, st.integers(1, 18)),  # killed at a checkpoint
    st.tuples(st.just("concurrent"), subsets, subsets),  # two at once, the lock file deleted
    st.tuples(st.just("query"), st.none(), st.none()),
)


@settings(
    max_examples=5,
    deadline=None,
    phases=[Phase.explicit, Phase.reuse, Phase.generate],  # no shrinking: each step is a process
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(sequence=st.lists(ops, min_size=2, max_size=4))
def test_the_store_is_the_union_of_completed_ingests(pool, tmp_path, sequence):
    run = tmp_path / f"run-{time.monotonic_ns()}"
    store = run / "store"
    completed: set[str] = set()
    for step, (kind, a, b) in enumerate(sequence):
        if kind == "ingest":
            raw = _raw(pool, run, f"raw-{step}", a)
            generation = _generation(store)
            done = subprocess.run(_cmd(raw, store), env=_env(b), capture_output=True, timeout=300)
            if done.returncode == -signal.SIGKILL:
                if _generation(store) > generation:  # killed after its commit
                    completed.update(a)
            else:
                assert done.returncode == 0, done.stderr[-2000:]
                completed.update(a)
        elif kind == "concurrent":
            first = subprocess.Popen(
                _cmd(_raw(pool, run, f"raw-{step}", a), store),
                env=_env(),
                stderr=subprocess.PIPE,
            )
            lock = store / ".lock"
            deadline = time.monotonic() + 30
            while not lock.exists() and first.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            lock.unlink(missing_ok=True)
            second = subprocess.run(
                _cmd(_raw(pool, run, f"raw-{step}b", b), store),
                env=_env(),
                capture_output=True,
                timeout=300,
            )
            first.wait(timeout=300)
            assert first.returncode == 0 and second.returncode == 0, second.stderr[-2000:]
            completed.update(a)
            completed.update(b)
        else:
            before = _state(store)
            if mpvbench.open_store(store).exists:
                with pytest.raises(StoreError):
                    mpvbench.open_store(store).sql(f"COPY (SELECT 1) TO '{store}/manifest.json'")
            assert _state(store) == before
        assert _state(store) == {f: pool["expected"][f] for f in completed}
        if mpvbench.open_store(store).exists or store.exists():
            assert mpvbench.open_store(store).check() == []


def _generation(store) -> int:
    try:
        return mpvbench.open_store(store).manifest["generation"]
    except StoreError:
        return -1

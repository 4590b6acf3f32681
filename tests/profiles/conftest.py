"""A sample store (``mpvbench sample`` + ingest) shared by the profile tests."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

import mpvbench
from mpvbench import _schema

SEED = 7
START = "2024-03-25"
DAYS = 14
#: answer-key fault kinds and the check that a validation reports for them
FAULT_CHECKS = {"outage_zeros": "outage", "stuck_value": "stuck", "inverted_sign": "inverted_sign"}


@pytest.fixture(scope="session")
def sample_raw(tmp_path_factory) -> Path:
    from mpvbench.sample import generate_sample

    raw = tmp_path_factory.mktemp("sample") / "raw"
    generate_sample(raw, seed=SEED, start=START, days=DAYS)
    return raw


@pytest.fixture(scope="session")
def answer_key(sample_raw) -> dict:
    return json.loads((sample_raw / "answer_key.json").read_text())


def answer_key_flags(answer_key: dict) -> pa.Table:
    """The flags a correct validation reports for the sample's outages, stuck runs and the
    meter wired the other way.

    The answer key gives each fault's true UTC span ``[start, end)``; a flag period runs from
    its first to its last flagged reading, so ``end`` is taken one second earlier.
    """
    rows = [
        {
            "system_id": f["system_id"],
            "start": pd.Timestamp(f["start"]),
            "end": pd.Timestamp(f["end"]) - pd.Timedelta("1s"),
            "check": FAULT_CHECKS[f["kind"]],
            "severity": "warning",
            "detail": f["detail"],
            "n_readings": 1,
            "validation_id": "answer-key",
        }
        for f in answer_key["faults"]
        if f["kind"] in FAULT_CHECKS
    ]
    return pa.Table.from_pylist(rows, schema=_schema.FLAGS)


def _ingest(raw: Path, store_path: Path):
    from mpvbench.ingest import ingest

    store = mpvbench.open_store(store_path)
    ingest(raw, store=store, progress=False)
    return store


@pytest.fixture(scope="session")
def _ingested(sample_raw, tmp_path_factory) -> Path:
    """The sample ingested once; tests get copies of the folder."""
    path = tmp_path_factory.mktemp("ingested") / "store"
    _ingest(sample_raw, path)
    return path


@pytest.fixture(scope="session")
def sample_store(_ingested, answer_key, tmp_path_factory):
    """Sample ingested, with the answer key's outage and stuck periods in ``flags``."""
    path = tmp_path_factory.mktemp("store") / "store"
    shutil.copytree(_ingested, path)
    store = mpvbench.open_store(path)
    with store.transaction() as tx:
        tx.replace("flags", answer_key_flags(answer_key))
        tx.commit()
    return store


@pytest.fixture
def fresh_store(_ingested, tmp_path):
    """Sample ingested, no flags (a function-scoped store the test may write to)."""
    shutil.copytree(_ingested, tmp_path / "store")
    return mpvbench.open_store(tmp_path / "store")


def true_daily_energy_wh(system_id: str, *, seed: int = SEED) -> pd.Series:
    """Energy per local day that the sample's physics produced before any fault was injected.

    The answer key's ``daily_e_wh`` is the energy after faults (0 on an outage day); the
    generator's physics is deterministic per seed, so it is re-run here with the generator's
    own random streams (``mpvbench.sample._generate.generate``) without the faults.
    """
    from mpvbench.sample._fleet import SITES, SYSTEMS
    from mpvbench.sample._physics import STEP_S, period_times, simulate_system, simulate_weather

    j, spec = next((j, s) for j, s in enumerate(SYSTEMS) if s.system_id == system_id)
    k, site = next((k, s) for k, s in enumerate(SITES.values()) if s.site_id == spec.site)
    times = period_times(START, DAYS, site.timezone)
    rng = np.random.default_rng([seed, 0, k])
    force_clear = int(rng.integers(1, DAYS - 1))
    weather = simulate_weather(site, times, START, rng, force_clear=force_clear)
    truth = simulate_system(spec, weather, np.random.default_rng([seed, 1, j]))
    e = np.clip(truth.p_ac_w, 0.0, None) * STEP_S / 3600.0
    days = times.tz_convert(site.timezone).strftime("%Y-%m-%d")
    return pd.Series(e, index=days).groupby(level=0).sum()

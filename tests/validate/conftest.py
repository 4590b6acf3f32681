"""Fixtures of the validation tests: a sample with its answer key, ingested into a store."""

from __future__ import annotations

import json

import pytest

import mpvbench
from mpvbench.ingest import ingest
from mpvbench.sample import generate_sample

#: the seed of the known-answer tests (any seed works; one is pinned so a failure replays)
SEED = 7


@pytest.fixture(scope="module")
def sample_store(tmp_path_factory):
    """(store, answer key) of a 14-day sample ingested into a fresh store."""
    base = tmp_path_factory.mktemp("validate-sample")
    raw = base / "raw"
    generate_sample(raw, seed=SEED)
    store = mpvbench.open_store(base / "store")
    ingest(raw, store=store, progress=False)
    key = json.loads((raw / "answer_key.json").read_text())
    return store, key, raw

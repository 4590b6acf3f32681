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


def record_rewrite(store, path) -> None:
    """Record a committed file's new bytes in the manifest (size and sha256), as if the store
    itself had written them: a writer's bug that let bad rows in, not damage on disk (damage,
    a file changed after its commit, is refused before any schema is checked)."""
    import hashlib

    manifest_path = store.path / "manifest.json"
    manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    rel = path.relative_to(store.path.resolve()).as_posix()
    data = path.read_bytes()
    manifest["files"][rel] = {"size_bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    manifest_path.write_text(json.dumps(manifest), encoding="utf-8")

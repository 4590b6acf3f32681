"""Ingesting the 2024-08 release records its manifest id and checksums in the store.

The pipeline's side (a ``release_id`` column in ``ingests``, a ``releases`` table filled from
``mpvbench.releases.provenance``) is wired in ``mpvbench/ingest/pipeline.py``; until then this
test is expected to fail, strictly, so that the marker is removed as soon as it passes.
"""

from __future__ import annotations

import pytest

import mpvbench
from mpvbench.ingest import ingest
from mpvbench.releases import RELEASES, get_release

pytestmark = pytest.mark.shared


def test_ingest_records_release_id_and_checksums(mpvbench_release, tmp_path):
    ingest(mpvbench_release, store=tmp_path / "store", progress=False)
    store = mpvbench.open_store(tmp_path / "store")
    files = store.sql("SELECT path, sha256, release_id FROM ingests WHERE status = 'ok'")
    rel = get_release("mpvbench-2024-08-01")
    assert sorted(files.sha256) == sorted(f.sha256 for f in rel.files)
    assert set(files.release_id) == {"mpvbench-2024-08-01"}
    held = store.sql("SELECT * FROM releases")
    assert list(held.columns) == RELEASES.names
    (row,) = held.to_dict(orient="records")
    assert row["release_id"] == rel.id and row["commit"] == rel.commit
    assert row["complete"] and row["files_matched"] == 9 and row["licence"] == "BSD-2-Clause"

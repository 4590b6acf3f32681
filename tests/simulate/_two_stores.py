"""Two small sample stores (different seeds) and the demo study cut short, for re-run tests.

Each store is what a user gets from ``mpvbench sample`` + ``ingest`` + ``validate`` +
``profiles``: the same fleet and period, different weather and noise (seed), so the MPV profiles
and hence the grid metrics of the two runs differ. Store B also records one MPVBench release in
its ``releases`` table, as an ingest of a downloaded release would, so that ``run.json`` has a
release id to pin.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path

import pyarrow as pa

import mpvbench
from mpvbench import _schema

REPO = Path(__file__).resolve().parents[2]
DEMO_STUDY = REPO / "examples" / "demo-study.toml"
#: the sample covers 29 March to 4 April 2024 (local days); the demo simulates 2 April
SAMPLE_START = "2024-03-29"
SAMPLE_DAYS = 7
SEEDS = (11, 12)
#: the release id written into store B
RELEASE_B = "mpvbench-2024-09-01"
#: 08:00-12:00 local time of the demo's day: the MPVs generate, the BES charge
STUDY_START = "2016-04-02T08:00:00+02:00"
STUDY_STEPS = 16


def make_store(root: Path, seed: int, *, release_id: str | None = None):
    """A sample store built like ``make demo`` does, with profiles; optionally one release row."""
    from mpvbench.ingest import ingest
    from mpvbench.profiles import build_profiles
    from mpvbench.sample import generate_sample
    from mpvbench.validate import validate_store

    raw = root / "raw"
    generate_sample(raw, seed=seed, start=SAMPLE_START, days=SAMPLE_DAYS)
    store = mpvbench.open_store(root / "store")
    ingest(raw, store=store, progress=False)
    validate_store(store)
    build_profiles(store)
    if release_id is not None:
        ingest_id = str(store.sql("SELECT max(ingest_id) AS i FROM ingests")["i"][0])
        row = {f.name: None for f in _schema.RELEASES}
        row.update(
            release_id=release_id,
            dataset="MPVBench",
            commit="0" * 40,
            licence="CC-BY-4.0",
            files_in_release=0,
            files_matched=0,
            files_unverified=0,
            files_modified=0,
            complete=True,
            manifest_sha256="0" * 64,
            ingest_id=ingest_id,
            recorded_at=dt.datetime(2024, 9, 1, tzinfo=dt.timezone.utc),
        )
        with store.transaction() as tx:
            tx.replace("releases", pa.Table.from_pylist([row], schema=_schema.RELEASES))
            tx.commit()
    return store


def short_demo_study():
    """``examples/demo-study.toml`` with 16 steps of its day and two of its three strategies."""
    from mpvbench.simulate.config import load_study

    study = load_study(DEMO_STUDY)
    base = dataclasses.replace(study.base, start=STUDY_START, n_steps=STUDY_STEPS)
    return dataclasses.replace(
        study, base=base, outputs="metrics", sweep={"strategy": ["PV-BES-1", "PV-BES-2"]}
    )

"""Gap filling on the real MPVBench release (read in place from ../shared).

Six fully measured days of system 1b (two blocks of three, in spring and summer 2024, when all
four Pforzheim systems logged) are hidden and filled from the same-site systems. The bound,
15 % on the energy of the hidden days together, is the issue's aim for same-site fills;
``benchmarks/bench_gapfill.py`` measures the full picture (24 days, without same-site systems,
against baselines).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

import mpvbench
from mpvbench.ingest import ingest
from mpvbench.profiles import fill_systems, resample_system

pytestmark = pytest.mark.shared

HIDDEN = ["2024-04-18", "2024-04-19", "2024-04-20", "2024-07-02", "2024-07-03", "2024-07-04"]
TOLERANCE = 0.15


@pytest.fixture(scope="module")
def release_store(mpvbench_release, tmp_path_factory):
    store = mpvbench.open_store(tmp_path_factory.mktemp("release") / "store")
    ingest(mpvbench_release, store=store, progress=False)
    return store


def test_hidden_days_are_filled_from_the_same_site(release_store):
    systems = release_store.systems()
    pf = systems.loc[systems["site"] == "pforzheim", "system_id"].tolist()
    assert sorted(pf) == ["1a", "1b", "2a", "2b"]
    intervals = {}
    for sid in pf:
        r = release_store.readings(system_ids=[sid], columns=["ts", "p_w", "e_wh", "interval_s"])
        intervals[sid] = resample_system(r, system_id=sid, resolution_s=900.0)
    target = intervals["1b"]
    local_day = pd.DatetimeIndex(target.starts_ns, tz="UTC").tz_convert("Etc/GMT-1")
    mask = np.isin(local_day.strftime("%Y-%m-%d"), HIDDEN)
    assert mask.sum() == 6 * 96 and (target.covered_s[mask] >= 900.0 - 1e-6).all()
    truth = target.e_wh[mask].sum()
    assert truth > 6 * 500.0  # the hidden days produced
    hidden = dataclasses.replace(
        target,
        e_wh=np.where(mask, 0.0, target.e_wh),
        covered_s=np.where(mask, 0.0, target.covered_s),
    )
    prof = fill_systems(
        [hidden, *(intervals[s] for s in pf if s != "1b")], systems, resolution_s=900.0
    )
    prof = prof[prof["system_id"] == "1b"].reset_index(drop=True)
    assert set(prof.loc[mask, "source"]) == {"modelled"}
    assert prof.loc[mask, "e_wh"].sum() == pytest.approx(truth, rel=TOLERANCE)
    # without the same-site systems, 3-day gaps are still filled (from the system's own days)
    alone = fill_systems([hidden], systems, resolution_s=900.0)
    assert alone.loc[mask, "source"].eq("modelled").all()

"""Resumable studies: killed with SIGKILL at many points, then run again; Dask and local workers.

``mpvbench simulate`` calls ``mpvbench._faults.checkpoint`` between every step that changes a
file of the results folder (part files written, flushed, committed; manifest entries; the merge
into the final tables; the final renames). ``MPVBENCH_CRASH_AT=N`` SIGKILLs the process at the
N-th. After a crash, running the same command again must end with a results folder identical to
that of an uninterrupted run (same tables, values and grids), and a changed study in that folder
must be refused with what differs.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from mpvbench.errors import ConfigError
from mpvbench.simulate.config import ScenarioConfig, StudyConfig
from mpvbench.simulate.study import TABLE_SCHEMAS, open_results, run_study

pytestmark = pytest.mark.slow

N_POINTS = 6

STUDY = """
name = "resume"
seed = 5
repeats = 1
outputs = "all"

[base]
grid = "1-LV-rural1--2-sw"
start = "2016-06-01 08:00"
n_steps = 8

[base.noise]
load_sigma = 0.05

[sweep]
beta = [0.0, 0.5, 1.0]
"""


def _simulate(study: Path, out: Path, crash_at=None, extra=()):
    env = dict(os.environ)
    env.pop("MPVBENCH_CRASH_AT", None)
    env["MPVBENCH_STORE"] = str(study.parent / "no-store")
    if crash_at is not None:
        env["MPVBENCH_CRASH_AT"] = str(crash_at)
    return subprocess.run(
        [sys.executable, "-m", "mpvbench", "simulate", str(study), "--out", str(out), *extra],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=study.parent,
    )


def assert_same_results(a: Path, b: Path) -> None:
    for name in [*TABLE_SCHEMAS, "scenarios", "metrics"]:
        left = pd.read_parquet(a / f"{name}.parquet")
        right = pd.read_parquet(b / f"{name}.parquet")
        pd.testing.assert_frame_equal(left, right, check_exact=True, obj=name)
    grids_a = sorted(p.name for p in (a / "grids").iterdir())
    assert grids_a == sorted(p.name for p in (b / "grids").iterdir())
    for name in grids_a:
        assert (a / "grids" / name).read_text() == (b / "grids" / name).read_text(), name
    assert not (a / ".run").exists()


@pytest.fixture(scope="module")
def crash_setup(tmp_path_factory):
    base = tmp_path_factory.mktemp("resume")
    study = base / "study.toml"
    study.write_text(STUDY, encoding="utf-8")
    reference = base / "reference"
    done = _simulate(study, reference)
    assert done.returncode == 0, done.stderr[-2000:]
    listing = _simulate(study, base / "listing", crash_at="list")
    points = [line for line in listing.stderr.splitlines() if line.startswith("checkpoint ")]
    assert len(points) >= N_POINTS, points
    return {"study": study, "reference": reference, "points": points}


@pytest.mark.parametrize("k", range(N_POINTS))
def test_killed_study_resumes_to_the_same_results(crash_setup, tmp_path, k):
    points = crash_setup["points"]
    n = len(points)
    point = 1 + round(k * (n - 1) / (N_POINTS - 1))  # first, last and evenly in between
    out = tmp_path / "res"
    crashed = _simulate(crash_setup["study"], out, crash_at=point)
    assert crashed.returncode == -signal.SIGKILL, (points[point - 1], crashed.stderr[-2000:])
    if not (out / ".run").exists():  # killed after the run folder was dropped: complete
        assert_same_results(out, crash_setup["reference"])
        return
    resumed = _simulate(crash_setup["study"], out)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert_same_results(out, crash_setup["reference"])


def test_changed_study_in_an_interrupted_folder_is_refused(crash_setup, tmp_path):
    out = tmp_path / "res"
    # killed once the first scenario is committed
    first_entry = next(
        i for i, line in enumerate(crash_setup["points"], 1) if "manifest entry" in line
    )
    crashed = _simulate(crash_setup["study"], out, crash_at=first_entry)
    assert crashed.returncode == -signal.SIGKILL
    changed = tmp_path / "changed.toml"
    changed.write_text(STUDY.replace("n_steps = 8", "n_steps = 6"), encoding="utf-8")
    refused = _simulate(changed, out)
    assert refused.returncode == 1
    last = refused.stderr.strip().splitlines()[-1]
    assert last.startswith("Error: ") and "unfinished run of a different study" in last
    assert "base.n_steps: 8 there, 6 now" in last
    resumed = _simulate(crash_setup["study"], out, extra=["--resume"])
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed: 2 of 3" in resumed.stderr
    assert_same_results(out, crash_setup["reference"])


def test_resume_flag_needs_a_run_to_resume(tmp_path):
    study = StudyConfig(base=ScenarioConfig(scenario_id="b", n_steps=2))
    with pytest.raises(ConfigError, match="nothing to resume"):
        run_study(study, out=tmp_path / "res", resume=True, progress=False)


def _small_study() -> StudyConfig:
    base = ScenarioConfig(
        scenario_id="b",
        grid="1-LV-rural1--2-sw",
        start="2016-06-01 10:00",
        n_steps=6,
        noise={"pv_sigma": 0.05},
        qcontrol={"mode": "qv", "v3_pu": 1.03, "v4_pu": 1.05},
    )
    return StudyConfig(name="dask", base=base, sweep={"beta": [0.3, 1.0]}, repeats=2, seed=3)


def test_workers_and_dask_cluster_give_identical_results(tmp_path):
    distributed = pytest.importorskip("distributed")
    study = _small_study()
    serial = run_study(study, out=tmp_path / "w1", progress=False)
    two = run_study(study, out=tmp_path / "w2", workers=2, progress=False)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        on_dask = run_study(
            study, out=tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False
        )
    assert on_dask.n_computed == 4
    for other in (two, on_dask):
        assert_same_results(serial.path, other.path)
    # the identity of the data is recorded: no store here
    ident = open_results(on_dask.path).identity
    assert ident["store"] == {"path": None, "profiles_sha256": None, "ingest_ids": []}
    assert ident["study"] == dataclasses.replace(study).to_dict()

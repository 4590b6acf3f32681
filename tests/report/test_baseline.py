"""The beta = 0 baseline study: same seeds, the MPV-only parameters folded, pairs found.

No simulation here: the seeds and pairs follow from :meth:`StudyConfig.scenarios` alone. That a
baseline scenario reproduces the loads, PV and batteries of its scenario is checked by running
both: the transformer-side tables differ only where MPVs feed in (last test).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from mpvbench.simulate.baseline import MPV_ONLY_KEYS, baseline_pairs, baseline_study
from mpvbench.simulate.config import ScenarioConfig, StudyConfig


def _frame(configs, n_mpv) -> pd.DataFrame:
    rows = []
    for c in configs:
        row = c.flat()
        row["n_mpv"] = n_mpv(c)
        rows.append(row)
    return pd.DataFrame(rows)


def _study(crn: bool) -> StudyConfig:
    return StudyConfig(
        name="s",
        seed=11,
        repeats=2,
        common_random_numbers=crn,
        base=ScenarioConfig(scenario_id="b", n_steps=4),
        sweep={
            "beta": [0.5, 1.0],
            "gamma2_wp": [800.0, 2000.0],
            "strategy": ["PV-BES-1", "PV-BES-2"],
        },
    )


@pytest.mark.parametrize("crn", [True, False])
def test_every_scenario_gets_a_baseline_with_its_seed(crn):
    study = _study(crn)
    base = baseline_study(study)
    assert base.name == "s-beta0" and base.seed == study.seed and base.repeats == study.repeats
    assert base.base.beta == 0.0 and base.base.alpha_target is None
    originals, witnesses = study.scenarios(), base.scenarios()
    if crn:  # the MPV-only keys are folded: 2 strategies x 2 repeats
        assert list(base.sweep) == ["strategy"] and len(witnesses) == 4
    else:  # the shape is kept, so that every index (hence seed) is the same
        assert len(witnesses) == len(originals)
        assert [c.seed for c in witnesses] == [c.seed for c in originals]
    pairs = baseline_pairs(_frame(originals, lambda c: 13), _frame(witnesses, lambda c: 0))
    assert set(pairs) == {c.scenario_id for c in originals}
    by_id = {c.scenario_id: c for c in witnesses}
    for c in originals:
        w = by_id[pairs[c.scenario_id]]
        assert w.seed == c.seed and w.strategy == c.strategy and w.beta == 0.0
        same = {k: v for k, v in c.flat().items() if k not in (*MPV_ONLY_KEYS, "scenario_id")}
        assert same == {k: w.flat()[k] for k in same}


def test_only_scenarios_without_mpvs_are_baselines():
    study = _study(True)
    frame = _frame(study.scenarios(), lambda c: 7)
    assert baseline_pairs(frame, frame) == {}
    # the study's own beta = 0 scenario serves every beta of its seed and strategy
    with_zero = dataclasses.replace(study, sweep={**study.sweep, "beta": [0.0, 1.0]})
    frame = _frame(with_zero.scenarios(), lambda c: 0 if c.beta == 0 else 7)
    pairs = baseline_pairs(frame, frame)
    assert len(pairs) == len(frame)
    seeds = frame.set_index("scenario_id")["seed"]
    assert all(seeds[a] == seeds[b] for a, b in pairs.items())


def test_a_baseline_run_keeps_loads_pv_and_batteries(tmp_path):
    """Same seed without MPVs: loads and PV identical, only the MPV rows gone."""
    from mpvbench.simulate.study import run_study

    study = StudyConfig(
        name="k",
        seed=5,
        base=ScenarioConfig(
            scenario_id="b", start="2016-07-25T10:00:00+02:00", n_steps=4, beta=1.0
        ),
        sweep={"gamma1_w": [600.0, 800.0]},
    )
    a = run_study(study, out=tmp_path / "a", progress=False)
    b = run_study(baseline_study(study), out=tmp_path / "b", progress=False)
    assert len(b.scenarios) == 1
    ea, eb = a.element, b.element
    for kind in ("load", "pv"):
        x = ea[(ea.scenario_id == "s0001") & (ea.element_type == kind)]
        y = eb[eb.element_type == kind]
        assert np.array_equal(x["p_mw"].to_numpy(), y["p_mw"].to_numpy())
    assert (eb.element_type == "mpv").sum() == 0 and (ea.element_type == "mpv").sum() > 0
    assert set(b.storage["storage"]) == set(a.storage["storage"])

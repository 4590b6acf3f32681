"""Grid studies take their MPV profiles from the store's profiles, and say where they came from."""

from __future__ import annotations

import pytest

from mpvbench.errors import ConfigError
from mpvbench.profiles import build_profiles
from mpvbench.simulate import run_study
from mpvbench.simulate.cli import mpv_sources_lines
from mpvbench.simulate.config import study_from_dict

STUDY = {
    "name": "profiles-to-grid",
    "seed": 3,
    "outputs": "metrics",
    "base": {
        "grid": "1-LV-rural1--2-sw",
        "start": "2016-03-30T00:00:00+02:00",  # the sample covers 25 March - 7 April
        "n_steps": 96,
        "beta": 0.5,
        "profile_source": "store",
        "strategy": "none",
    },
}


def _study(**base):
    return study_from_dict({**STUDY, "base": {**STUDY["base"], **base}})


def test_study_counts_its_mpv_values_by_profile_source(sample_store):
    build_profiles(sample_store)
    result = run_study(_study(), store=sample_store, progress=False)
    row = result.scenarios.iloc[0]
    assert row["profile_source_used"] == "store"
    counts = {
        k: int(row[f"mpv_values_{k}"]) for k in ("measured", "interpolated", "modelled", "simbench")
    }
    assert sum(counts.values()) == 96 * int(row["n_mpv"])
    assert counts["measured"] > counts["modelled"] > 0 and counts["simbench"] == 0
    lines = mpv_sources_lines(result)
    assert lines[0].startswith("MPV values: ") and "measured" in lines[0]


def test_store_without_profiles_for_the_dates(fresh_store):
    # readings, but no profiles built: the simulation does not resample readings itself
    with pytest.raises(ConfigError, match="mpvbench profiles"):
        run_study(_study(), store=fresh_store, progress=False)
    build_profiles(fresh_store)
    summer = _study(start="2016-07-01T00:00:00+02:00", profile_source="auto")
    result = run_study(summer, store=fresh_store, progress=False)
    row = result.scenarios.iloc[0]
    assert row["profile_source_used"] == "simbench"
    assert "no usable MPV data" in row["profile_note"]
    assert int(row["mpv_values_simbench"]) == 96 * int(row["n_mpv"])
    assert any(
        line.startswith("Warning: the store has no usable MPV data")
        for line in mpv_sources_lines(result)
    )

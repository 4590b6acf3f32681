"""Hostile or broken inputs are refused quickly, in one line; small review findings."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpvbench.errors import ConfigError
from mpvbench.simulate.config import ScenarioConfig, StudyConfig, load_study, study_from_dict
from mpvbench.simulate.grids import load_grid
from mpvbench.simulate.study import StudyResult, grid_to_json

REPO = Path(__file__).resolve().parents[2]


def _one_line(exc: pytest.ExceptionInfo) -> str:
    message = str(exc.value)
    assert "\n" not in message
    return message


def test_study_file_that_is_not_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('name = "Stra\xdfe"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match="not a UTF-8 text file") as info:
        load_study(path)
    assert str(path) in _one_line(info)


def test_deeply_nested_toml_is_refused_before_parsing(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("a = " + "[" * 3000 + "]" * 3000 + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="nested 3000 deep") as info:
        load_study(path)
    _one_line(info)


def test_a_million_combinations_refused_with_count_and_limit(monkeypatch):
    monkeypatch.delenv("MPVBENCH_MAX_SCENARIOS", raising=False)
    sweep = {"beta": [i / 1000 for i in range(1000)], "gamma1_w": [100.0 + i for i in range(1000)]}
    with pytest.raises(ConfigError, match="1,000,000 scenarios") as info:
        study_from_dict({"sweep": sweep})
    assert "MPVBENCH_MAX_SCENARIOS" in _one_line(info)


def test_huge_repeats_refused_and_the_limit_can_be_raised(monkeypatch):
    with pytest.raises(ConfigError, match="1,000,000,000 scenarios"):
        study_from_dict({"repeats": 10**9})
    monkeypatch.setenv("MPVBENCH_MAX_SCENARIOS", "2")
    with pytest.raises(ConfigError, match="3 scenarios .* limit of 2"):
        study_from_dict({"repeats": 3})
    monkeypatch.setenv("MPVBENCH_MAX_SCENARIOS", "3")
    assert study_from_dict({"repeats": 3}).n_scenarios == 3


def test_start_far_outside_the_profile_year():
    with pytest.raises(ConfigError, match="start .*outside the years 1900-2200") as info:
        ScenarioConfig(scenario_id="a", start="9999-06-01")
    _one_line(info)
    with pytest.raises(ConfigError, match="n_steps: at most 35136"):
        ScenarioConfig(scenario_id="a", n_steps=10**9)


@pytest.fixture(scope="module")
def grid_json(tmp_path_factory) -> Path:
    net = load_grid("1-LV-rural1--2-sw")
    path = tmp_path_factory.mktemp("grid") / "grid.json"
    path.write_text(grid_to_json(net), encoding="utf-8")
    return path


def test_json_that_is_not_a_pandapower_grid(tmp_path, grid_json):
    other = tmp_path / "other.json"
    other.write_text('{"version": "1", "bus": []}', encoding="utf-8")
    with pytest.raises(ConfigError, match="is not a pandapower grid") as info:
        load_grid(other)
    _one_line(info)
    assert len(load_grid(grid_json).bus) == 15  # a real grid file still loads


def test_grid_json_naming_a_module_is_refused_and_the_module_never_imported(
    tmp_path, grid_json, monkeypatch
):
    marker = tmp_path / "imported"
    (tmp_path / "mpv_hostile_mod.py").write_text(
        f"open({str(marker)!r}, 'w').write('x')\n", encoding="utf-8"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    text = grid_json.read_text(encoding="utf-8")
    assert '"_module": "pandas.core.frame"' in text
    hostile = tmp_path / "hostile.json"
    hostile.write_text(
        text.replace('"_module": "pandas.core.frame"', '"_module": "mpv_hostile_mod"', 1),
        encoding="utf-8",
    )
    with pytest.raises(ConfigError, match="mpv_hostile_mod") as info:
        load_grid(hostile)
    _one_line(info)
    from mpvbench.simulate.config import check_grid

    with pytest.raises(ConfigError, match="refused"):
        check_grid(str(hostile))  # before any scenario of a study runs
    assert not marker.exists()
    assert "mpv_hostile_mod" not in sys.modules


def _grid_digest(hash_seed: str) -> str:
    code = (
        "import hashlib, warnings; warnings.filterwarnings('ignore')\n"
        "from mpvbench.simulate.config import ScenarioConfig\n"
        "from mpvbench.simulate.study import run_scenario\n"
        "o = run_scenario(ScenarioConfig(scenario_id='a', n_steps=2, beta=0.5, seed=2))\n"
        "print(hashlib.sha256(o.grid_json().encode()).hexdigest())\n"
    )
    env = {**os.environ, "PYTHONHASHSEED": hash_seed}
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=REPO
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.strip().splitlines()[-1]


@pytest.mark.slow
def test_grid_json_is_the_same_in_every_process():
    # simbench builds some tables from sets: without a canonical column order the JSON text
    # followed the string hash seed of the process
    assert _grid_digest("1") == _grid_digest("2")


def test_sql_quotes_the_folder_path(tmp_path):
    folder = tmp_path / "it's; DROP"
    folder.mkdir()
    pd.DataFrame({"scenario_id": ["s1", "s2"], "x": [1.0, 2.0]}).to_parquet(
        folder / "metrics.parquet"
    )
    result = StudyResult(
        config=StudyConfig(), scenarios=pd.DataFrame(), metrics=pd.DataFrame(), path=folder
    )
    assert result.sql("SELECT sum(x) AS s FROM metrics").s.iloc[0] == 3.0


def test_numba_cache_falls_back_to_a_temporary_folder(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    code = (
        "import numpy as np\n"
        "import mpvbench.simulate._batched as bt\n"
        "q = np.zeros(1)\n"
        "bt.solve_qv_model(np.array([1.05]), np.eye(1) * 0.1, np.ones(1), q, np.ones(1) * 0.01,"
        " np.ones(1), 0.93, 0.97, 1.03, 1.07, 1e-13, 100)\n"
        "print(q[0])\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(blocker / "cache")}
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=REPO
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    assert "numba cannot write its cache" in done.stderr
    # q = f(1.05 + 0.1 q): -0.01 (1.05 + 0.1 q - 1.03) / 0.04 -> q = -0.0002 / 0.04 / (1 + 0.025)
    assert np.isclose(float(done.stdout.strip()), -0.005 / 1.025, rtol=1e-12)

"""numba's on-disk cache of the package's kernels: loaded in every new process, a damaged or
foreign entry compiled again instead of crashed on."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

_TOY = """
from mpvbench.simulate._numba_cache import njit


@njit()
def add_one(x):
    return x + 1
"""

_RUN_TOY = """
import json, sys
sys.path.insert(0, sys.argv[1])
import toy_kernels
value = toy_kernels.add_one(41)
stats = toy_kernels.add_one.stats
print(json.dumps({"value": value, "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values())}))
"""


def _toy_run(module_dir: Path, cache_dir: Path) -> tuple[dict, str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    done = subprocess.run(
        [sys.executable, "-c", _RUN_TOY, str(module_dir)],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stderr


@pytest.fixture
def toy(tmp_path):
    module_dir = tmp_path / "src"
    module_dir.mkdir()
    (module_dir / "toy_kernels.py").write_text(_TOY)
    cache_dir = tmp_path / "cache"
    first, _ = _toy_run(module_dir, cache_dir)
    assert first == {"value": 42, "hits": 0, "misses": 1}
    second, _ = _toy_run(module_dir, cache_dir)
    assert second == {"value": 42, "hits": 1, "misses": 0}  # a new process loads the entry
    (index,) = cache_dir.rglob("toy_kernels.add_one-*.nbi")
    (data,) = cache_dir.rglob("toy_kernels.add_one-*.nbc")
    return module_dir, cache_dir, index, data


def _garbage(path: Path) -> None:
    path.write_bytes(b"\x80\x04not a pickle at all" * 3)


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:20])


def _empty(path: Path) -> None:
    path.write_bytes(b"")


@pytest.mark.parametrize("damage", [_garbage, _truncate, _empty])
@pytest.mark.parametrize("which", ["index", "data"])
def test_a_damaged_entry_is_compiled_again_and_rewritten(toy, damage, which):
    module_dir, cache_dir, index, data = toy
    damage(index if which == "index" else data)
    third, stderr = _toy_run(module_dir, cache_dir)
    assert third == {"value": 42, "hits": 0, "misses": 1}
    assert "cannot be read" in stderr and "compiling" in stderr
    fourth, stderr = _toy_run(module_dir, cache_dir)  # the rewritten entry loads again
    assert fourth == {"value": 42, "hits": 1, "misses": 0}
    assert "cannot be read" not in stderr


def test_an_entry_of_another_numba_version_is_compiled_again(toy):
    module_dir, cache_dir, index, _ = toy
    raw = index.read_bytes()
    version_len = len(pickle.dumps(pickle.loads(raw)))
    index.write_bytes(pickle.dumps("0.1.0") + raw[version_len:])
    third, stderr = _toy_run(module_dir, cache_dir)
    assert third == {"value": 42, "hits": 0, "misses": 1}
    assert "cannot be read" not in stderr  # numba itself skips a foreign version
    fourth, _ = _toy_run(module_dir, cache_dir)
    assert fourth == {"value": 42, "hits": 1, "misses": 0}


_RUN_KERNELS = """
import json
import numpy as np
import numba
import mpvbench.simulate._batched as bt
import mpvbench.simulate.bes as bes
q = np.zeros(1)
bt.solve_qv_model(np.array([1.05]), np.eye(1) * 0.1, np.ones(1), q, np.ones(1) * 0.01,
                  np.ones(1), 0.93, 0.97, 1.03, 1.07, 1e-13, 100)
stats = {}
for module in (bt, bes):
    for name, obj in vars(module).items():
        if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.signatures:
            s = obj.stats
            stats[f"{module.__name__}.{name}"] = [sum(s.cache_hits.values()),
                                                  sum(s.cache_misses.values())]
print(json.dumps({"q": float(q[0]), "stats": stats}))
"""


def test_the_package_kernels_load_from_the_cache_in_a_new_process():
    """A first process may compile (or already load); a second one compiles nothing."""
    runs = []
    for _ in range(2):
        done = subprocess.run(
            [sys.executable, "-c", _RUN_KERNELS], capture_output=True, text=True, cwd=REPO
        )
        assert done.returncode == 0, done.stderr[-3000:]
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    # q = f(1.05 + 0.1 q) on the Q(V) curve: -0.01 (1.05 + 0.1 q - 1.03) / 0.04
    assert runs[1]["q"] == pytest.approx(-0.005 / 1.025, rel=1e-12)
    assert runs[1]["stats"], "no kernel ran"
    for name, (hits, misses) in runs[1]["stats"].items():
        assert misses == 0 and hits >= 1, (name, hits, misses)

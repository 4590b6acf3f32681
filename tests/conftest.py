"""Shared fixtures."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_RELEASE = REPO.parent / "shared" / "datasets" / "mpvbench-2024-08" / "data"

# The grid cache of the test run (inherited by every subprocess and worker): never the user's.
os.environ["MPVBENCH_CACHE_DIR"] = tempfile.mkdtemp(prefix="mpvbench-test-cache-")
atexit.register(shutil.rmtree, os.environ["MPVBENCH_CACHE_DIR"], ignore_errors=True)


@pytest.fixture(scope="session")
def mpvbench_release() -> Path:
    """The MPVBench 2024-08 release in ../shared, read in place (never copied)."""
    if not (SHARED_RELEASE / "p_watt.csv").is_file():
        pytest.skip(
            f"MPVBench release not found at {SHARED_RELEASE}: these tests read the real dataset "
            "beside the project checkout (../shared/datasets/mpvbench-2024-08), absent on a user's clone"
        )
    return SHARED_RELEASE


# Property-based tests explore new examples on every local run; in CI (CI=true) they replay a
# fixed sequence, so that a run's outcome depends only on the code under test.
from hypothesis import settings as _hypothesis_settings  # noqa: E402

_hypothesis_settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    _hypothesis_settings.load_profile("ci")

"""Hostile ``--config`` files and ``[validate]`` tables: one ``Error:`` line naming key and file,
before the store is read, and the store unchanged.

Every threshold declares a kind (``THRESHOLD_KINDS``) from which its valid range follows, so a
threshold added later is covered once it declares one; the last tests guard that.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from mpvbench.cli import cli
from mpvbench.errors import ConfigError
from mpvbench.validate import checks as C
from mpvbench.validate import validate_store


def _tree(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _refused(store, cfg: Path) -> str:
    """Run validate with ``cfg``; assert one Error line, exit 1, the store untouched."""
    before = _tree(store.path)
    result = CliRunner().invoke(
        cli,
        ["validate", "--store", str(store.path), "--config", str(cfg)],
        catch_exceptions=False,
    )
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    assert _tree(store.path) == before
    return lines[0]


@pytest.mark.parametrize(
    ("text", "key", "why"),
    [
        ("[validate]\nstuck_min_duration_s = nan\n", "stuck_min_duration_s", "not a finite"),
        ("[validate]\noutage_max_p_w = inf\n", "outage_max_p_w", "not a finite"),
        ("[validate]\nspike_half_window = -1\n", "spike_half_window", "out of range"),
        ("[validate]\nrating_peak_percentile = 500\n", "rating_peak_percentile", "out of range"),
        ("[validate]\noutage_min_duration_s = -3600\n", "outage_min_duration_s", "out of range"),
        ("[validate]\nsite_producing_share = 1.5\n", "site_producing_share", "out of range"),
        ("[validate]\nstuck_min_readings = 1e300\n", "stuck_min_readings", "out of range"),
        ("[validate]\nstuck_min_readings = 2.5\n", "stuck_min_readings", "whole number"),
        ("[validate]\nstuck_min_p_w = true\n", "stuck_min_p_w", "must be a number"),
        (
            "[systems.ka-mystrom.validate]\nclock_jump_max_s = 0\n",
            "clock_jump_max_s",
            "out of range",
        ),
    ],
)
def test_a_threshold_outside_its_kind_is_one_line_naming_key_and_file(
    sample_store, tmp_path, text, key, why
):
    store, _, _ = sample_store
    cfg = tmp_path / "validate.toml"
    cfg.write_text(text, encoding="utf-8")
    line = _refused(store, cfg)
    assert str(cfg) in line and key in line and why in line, line


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("systems = [1, 2]\n", "'systems' must be a table"),
        ("validate = 3\n", "[validate] must be a table"),
        ("[systems]\nka-mystrom = 1\n", "[systems.ka-mystrom] must be a table"),
        ("[validate]\nx = " + "[" * 5000 + "]" * 5000 + "\n", "nested"),
        ("[validate]\nstuck_min_p_w = { b = 1 }\n", "stuck_min_p_w"),
        ("\xff\xfe not text", "not UTF-8"),
    ],
)
def test_a_config_of_the_wrong_shape_is_one_line(sample_store, tmp_path, text, why):
    store, _, _ = sample_store
    cfg = tmp_path / "validate.toml"
    cfg.write_bytes(text.encode("latin-1") if text.startswith("\xff") else text.encode())
    line = _refused(store, cfg)
    assert str(cfg) in line and why in line, line


def _validate_subprocess(store, config: str, timeout: float = 120.0):
    """The real command line, with 4 GB of address space at most and a time limit: a config
    that is read forever (/dev/zero) or blocks (a FIFO) fails the test instead of the machine."""

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))

    return subprocess.run(
        [
            sys.executable,
            "-m",
            "mpvbench",
            "validate",
            "--store",
            str(store.path),
            "--config",
            config,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=limit,
        env={**os.environ, "MPVBENCH_CRASH_AT": ""},
    )


def test_a_fifo_or_a_device_is_refused_before_it_is_read(sample_store, tmp_path):
    store, _, _ = sample_store
    fifo = tmp_path / "config.toml"
    os.mkfifo(fifo)
    for config, kind in ((str(fifo), "is a FIFO"), ("/dev/zero", "is a device")):
        result = _validate_subprocess(store, config)
        assert result.returncode == 1, result.stderr
        assert "Traceback" not in result.stderr
        line = result.stderr.strip().splitlines()[-1]
        assert line.startswith(f"Error: {config}: {kind}"), line


def test_a_config_larger_than_a_config_can_be(sample_store, tmp_path):
    store, _, _ = sample_store
    cfg = tmp_path / "huge.toml"
    cfg.write_text("# padding\n" * 200_000, encoding="utf-8")
    assert "larger than a config file can be" in _refused(store, cfg)


def test_the_python_api_checks_thresholds_too(sample_store):
    store, _, _ = sample_store
    with pytest.raises(ConfigError, match="spike_jump_share = 2.0 is out of range"):
        validate_store(store, thresholds={"spike_jump_share": 2.0}, write=False)
    with pytest.raises(ConfigError, match="not a finite number"):
        C.Thresholds().updated({"night_min_p_w": float("nan")})


# -- every threshold declares its kind ------------------------------------------------------------


def test_every_threshold_declares_a_known_kind():
    """A threshold added to ``Thresholds`` must say what values it takes (one line in
    ``THRESHOLD_KINDS``), else only finiteness would be checked."""
    from mpvbench.validate._kinds import KINDS

    names = {f.name for f in dataclasses.fields(C.Thresholds)}
    assert set(C.THRESHOLD_KINDS) == names, sorted(names ^ set(C.THRESHOLD_KINDS))
    assert set(C.THRESHOLD_KINDS.values()) <= set(KINDS)


def test_every_default_is_valid_for_its_kind_and_ints_are_counts():
    from mpvbench.validate._kinds import KINDS

    defaults = C.Thresholds()
    for f in dataclasses.fields(C.Thresholds):
        kind = KINDS[C.THRESHOLD_KINDS[f.name]]
        assert C.Thresholds().updated({f.name: getattr(defaults, f.name)}) == defaults, f.name
        assert (f.type == "int") == kind.integer, f.name


def test_each_kind_is_documented():
    from mpvbench.validate import _kinds
    from mpvbench.validate._kinds import KINDS

    for name in KINDS:
        assert f"``{name}``" in _kinds.__doc__, name

"""Start-up of the CLI: what ``mpvbench --help``, each command's ``-h``, ``query`` and ``ingest``
import (no timings here; ``benchmarks/bench_startup.py`` measures them)."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import click
import pytest

from mpvbench.cli import _COMMANDS, _SHORT_HELP, cli

REPO = Path(__file__).resolve().parents[1]

#: packages that a start-up path must not import (they cost seconds together)
NEVER = {"numba", "pandapower", "simbench"}
#: what ``-h`` and ``--help`` need none of either
HEAVY = NEVER | {"pvlib", "scipy", "pandera", "pandas", "duckdb", "pyarrow", "matplotlib"}

_PROBE = """
import json, sys
from mpvbench.cli import cli
try:
    cli.main(json.loads(sys.argv[1]), prog_name="mpvbench")
except SystemExit as exc:
    code = exc.code
else:
    code = 0
print(json.dumps({"code": code, "modules": sorted(sys.modules)}), file=sys.stderr)
"""


def _run(args: list[str], cwd: Path = REPO, env: dict | None = None) -> tuple[str, set[str]]:
    """Run ``mpvbench ARGS`` in a fresh interpreter; its stdout and the modules it imported."""
    done = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps(args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, **(env or {})},
    )
    report = json.loads(done.stderr.strip().splitlines()[-1])
    assert report["code"] == 0, (args, done.stdout[-2000:], done.stderr[-2000:])
    return done.stdout, set(report["modules"])


def _top(modules: set[str]) -> set[str]:
    return {m.split(".")[0] for m in modules}


def test_static_short_help_is_each_commands_own():
    # untruncated (click shortens to 45 characters by default; the table keeps the whole text)
    assert set(_SHORT_HELP) == set(_COMMANDS)
    ctx = click.Context(cli)
    for name in _COMMANDS:
        command = cli.get_command(ctx, name)
        assert command.name == name
        assert _SHORT_HELP[name] == command.get_short_help_str(limit=sys.maxsize), name


def test_help_lists_every_command_without_importing_any():
    out, modules = _run(["--help"])
    command_modules = {target.split(":")[0] for target in _COMMANDS.values()}
    assert not modules & command_modules
    assert not _top(modules) & HEAVY, sorted(_top(modules) & HEAVY)
    words = " ".join(out.split())
    for name, text in _SHORT_HELP.items():
        assert f"{name} {' '.join(text.split())}" in words, name


def test_shell_completion_of_command_names_imports_no_command():
    env = {"_MPVBENCH_COMPLETE": "zsh_complete", "COMP_WORDS": "mpvbench s", "COMP_CWORD": "1"}
    done = subprocess.run(
        [sys.executable, "-c", "from mpvbench.cli import main; main()"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={**os.environ, **env},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()  # zsh: type, value, help per item
    items = {lines[i + 1]: lines[i + 2] for i in range(0, len(lines), 3) if lines[i] == "plain"}
    assert items == {name: _SHORT_HELP[name] for name in ("sample", "simulate")}
    probe = (
        "import sys, atexit\n"
        "atexit.register(lambda: print(sorted(sys.modules), file=sys.stderr))\n"
        "from mpvbench.cli import main; main()\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={**os.environ, **env},
    )
    modules = set(eval(done.stderr.strip().splitlines()[-1]))  # noqa: S307 - our own list
    assert not modules & {target.split(":")[0] for target in _COMMANDS.values()}


@pytest.mark.parametrize("name", sorted(_COMMANDS))
def test_command_help_imports_no_heavy_package(name):
    out, modules = _run([name, "-h"])
    assert f"mpvbench {name}" in out
    assert not _top(modules) & HEAVY, sorted(_top(modules) & HEAVY)


def test_query_and_ingest_import_neither_numba_nor_pandapower(tmp_path):
    from mpvbench.sample import generate_sample

    generate_sample(tmp_path / "raw", seed=3, days=7)
    store = str(tmp_path / "store")
    out, modules = _run(["ingest", str(tmp_path / "raw"), "--store", store])
    assert "ingested" in out
    assert not _top(modules) & (NEVER | {"pvlib", "scipy", "pandera", "matplotlib"})
    out, modules = _run(["query", "SELECT 1 AS one", "--store", store, "--format", "csv"])
    assert out.split() == ["one", "1"]
    assert not _top(modules) & (NEVER | {"pvlib", "scipy", "pandera", "matplotlib"})


@pytest.mark.parametrize(
    "package",
    [
        "mpvbench",
        "simulate",
        "store",
        "report",
        "validate",
        "profiles",
        "sample",
        "releases",
        "ingest",
    ],
)
def test_lazy_packages_keep_their_public_names(package):
    name = package if package == "mpvbench" else f"mpvbench.{package}"
    module = importlib.import_module(name)
    for attr in module.__all__:
        assert getattr(module, attr) is not None, (name, attr)
        assert attr in dir(module), (name, attr)
    with pytest.raises(AttributeError):
        module.no_such_name  # noqa: B018


def test_importing_the_packages_loads_nothing_heavy():
    code = (
        "import sys\n"
        "import mpvbench.simulate, mpvbench.store, mpvbench.report, mpvbench.validate\n"
        "import mpvbench.profiles, mpvbench.sample, mpvbench.releases, mpvbench.ingest\n"
        "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert not set(done.stdout.split()) & HEAVY

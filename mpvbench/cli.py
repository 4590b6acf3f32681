"""The ``mpvbench`` command line: a thin layer over the Python API.

Each command lives next to the code it drives and is imported only when it runs; ``mpvbench
--help`` and shell completion list the commands from a table of their short help, so that they
import none of them (and none of numba, pandapower, pandas or DuckDB). Library errors (:class:`mpvbench.errors.MpvbenchError`) become a
one-line ``Error: ...`` on stderr and a non-zero exit code; nobody sees a traceback.
"""

from __future__ import annotations

import importlib
import sys
from typing import TYPE_CHECKING

import click

from mpvbench import __version__
from mpvbench.errors import MpvbenchError

if TYPE_CHECKING:
    from click.shell_completion import CompletionItem

#: command name -> "module:attribute" of its click command
_COMMANDS = {
    "sample": "mpvbench.sample.cli:sample_command",
    "ingest": "mpvbench.ingest.cli:ingest_command",
    "query": "mpvbench.store.cli:query_command",
    "check": "mpvbench.store.cli:check_command",
    "profiles": "mpvbench.profiles.cli:profiles_command",
    "simulate": "mpvbench.simulate.cli:simulate_command",
    "hosting-capacity": "mpvbench.simulate.hosting_cli:hosting_capacity_command",
    "validate": "mpvbench.validate.cli:validate_command",
    "report": "mpvbench.report.cli:report_command",
    "download": "mpvbench.releases.cli:download_command",
    "diff": "mpvbench.releases.cli:diff_command",
    "export": "mpvbench.releases.cli:export_command",
}

#: command name -> its short help, as the command itself gives it (``get_short_help_str``);
#: ``mpvbench --help`` and shell completion list the commands from here without importing them
#: (tests/test_cli_startup.py keeps the two equal)
_SHORT_HELP = {
    "check": "Verify every committed file of the store against its manifest.",
    "diff": "Show what changed from STORE_A to STORE_B: systems, months, values, shifted rows.",
    "download": "Download an MPVBench release into OUT_DIR, every file checked against its sha256.",
    "export": "Export the store's profiles and systems as a Frictionless data package.",
    "hosting-capacity": (
        "The largest MPV concentration (or inverter / module power) before each grid limit."
    ),
    "ingest": "Read smart-plug logs and MPVBench releases under RAW_PATH into the store.",
    "profiles": "Build 15-minute, gap-filled generation profiles into the store.",
    "query": "Run read-only SQL over the store's DuckDB views.",
    "report": "Write an HTML report (figures as embedded PNG) of a results folder, or compare two.",
    "sample": "Write a synthetic raw dataset with injected faults and an answer key.",
    "simulate": "Run a grid-impact study and write its results folder.",
    "validate": "Check every table's schema and every system's data quality.",
}


class _LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(_COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = _COMMANDS.get(cmd_name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        return getattr(importlib.import_module(module_name), attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # click's own version imports every command to read its short help
        with formatter.section("Commands"):
            formatter.write_dl([(name, _SHORT_HELP[name]) for name in self.list_commands(ctx)])

    def shell_complete(self, ctx: click.Context, incomplete: str) -> list[CompletionItem]:
        from click.shell_completion import CompletionItem

        items = [
            CompletionItem(name, help=_SHORT_HELP[name])
            for name in self.list_commands(ctx)
            if name.startswith(incomplete)
        ]
        # the group's own options; click.Command.shell_complete, not Group's (no imports)
        return items + click.Command.shell_complete(self, ctx, incomplete)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except MpvbenchError as exc:
            click.echo(f"Error: {exc}", err=True)
            ctx.exit(1)
        except KeyboardInterrupt:
            click.echo("Error: interrupted", err=True)
            ctx.exit(130)


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="mpvbench")
def cli() -> None:
    """Balcony PV (mini-PV) measurements into profiles, and their impact on low-voltage grids.

    \b
    A first run on the project's own synthetic data:
      mpvbench sample raw/ --seed 42
      mpvbench ingest raw/ --store store/
      mpvbench query "SELECT system_id, count(*) FROM readings GROUP BY 1" --store store/

    The store defaults to $MPVBENCH_STORE, else ./mpvbench-store.
    """


def main(argv: list[str] | None = None) -> None:
    """Entry point of the console script."""
    cli.main(args=argv if argv is not None else sys.argv[1:], prog_name="mpvbench")

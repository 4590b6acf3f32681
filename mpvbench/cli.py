"""The ``mpvbench`` command line: a thin layer over the Python API.

Each command lives next to the code it drives and is imported only when it runs, so that
``mpvbench --help`` stays fast. Library errors (:class:`mpvbench.errors.MpvbenchError`) become a
one-line ``Error: ...`` on stderr and a non-zero exit code; nobody sees a traceback.
"""

from __future__ import annotations

import importlib
import sys

import click

from mpvbench import __version__
from mpvbench.errors import MpvbenchError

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


class _LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(_COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = _COMMANDS.get(cmd_name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        return getattr(importlib.import_module(module_name), attr)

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

"""``mpvbench validate``."""

from __future__ import annotations

import sys

import click

from mpvbench.store.cli import store_option


@click.command("validate")
@store_option
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@click.option(
    "--system", "system_ids", multiple=True, metavar="ID", help="Only this system (repeatable)."
)
@click.option(
    "--config",
    type=click.Path(dir_okay=False),
    help="TOML file with threshold overrides: [validate] and [systems.<id>.validate] "
    "(a systems.toml works as it is).",
)
@click.option("--no-write", is_flag=True, help="Report only; leave the flags table as it is.")
def validate_command(store_path, as_json, system_ids, config, no_write):
    """Check every table's schema and every system's data quality.

    Schema failures are errors (exit 1, naming table, column and rows); data-quality findings
    are warnings (exit 0) and are stored as flagged periods in the flags table, which a re-run
    replaces.

    \b
    Examples:
      mpvbench validate --store store/
      mpvbench validate --store store/ --system 1a --json
      mpvbench validate --store store/ --config raw/systems.toml
      mpvbench query "SELECT * FROM flags WHERE \\"check\\" = 'outage'" --store store/
    """
    from mpvbench.errors import StoreError
    from mpvbench.store import default_store_path, open_store
    from mpvbench.validate.report import format_json, format_table
    from mpvbench.validate.run import validate_store

    path = store_path or default_store_path()
    store = open_store(path)
    if not (store.path / "manifest.json").exists():
        raise StoreError(f"{store.path}: no store here (run `mpvbench ingest RAW --store {path}`)")
    bar = None
    progress = None
    if sys.stderr.isatty() and not as_json:
        from tqdm import tqdm

        bar = tqdm(desc="validate", unit="step", leave=False)

        def progress(label: str) -> None:
            bar.set_postfix_str(label[-40:])
            bar.update(1)

    try:
        report = validate_store(
            store,
            system_ids=list(system_ids) or None,
            config=config,
            write=not no_write,
            progress=progress,
        )
    finally:
        if bar is not None:
            bar.close()
    click.echo(format_json(report) if as_json else format_table(report))
    if not report.ok:
        for e in report.schema_errors[:20]:
            click.echo(f"Error: {e['message']}", err=True)
        sys.exit(1)

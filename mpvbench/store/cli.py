"""``mpvbench query``."""

from __future__ import annotations

import click

from mpvbench.store import default_store_path

#: The ``--store`` option of every command that reads or writes a store.
store_option = click.option(
    "--store",
    "store_path",
    type=click.Path(file_okay=False),
    help="Store folder [default: $MPVBENCH_STORE, else ./mpvbench-store].",
)


@click.command("query")
@click.argument("sql")
@store_option
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["table", "csv", "json"]),
    default="table",
    show_default=True,
    help="Output format.",
)
@click.option(
    "--max-rows",
    type=int,
    default=100,
    show_default=True,
    help="Rows shown by --format table (csv and json print all).",
)
@click.option(
    "--allow-path",
    "allow_paths",
    multiple=True,
    type=click.Path(exists=True),
    metavar="PATH",
    help="A file or folder outside the store that the query may read (repeatable).",
)
def query_command(sql, store_path, fmt, max_rows, allow_paths):
    """Run read-only SQL over the store's DuckDB views.

    Views: readings, systems, quarantine, duplicates, ingests, flags, profiles (see the README
    for columns). Only queries run (SELECT, WITH, FROM, DESCRIBE, SUMMARIZE, EXPLAIN): COPY,
    ATTACH, CREATE, INSERT, EXPORT, SET, INSTALL and LOAD are refused, and no file outside the
    store can be read unless named with --allow-path.

    \b
    Examples:
      mpvbench query "SELECT system_id, count(*) FROM readings GROUP BY 1"
      mpvbench query "SELECT reason, count(*) FROM quarantine GROUP BY 1" --format csv
      mpvbench query "SELECT * FROM systems" --format json
      mpvbench query "SELECT * FROM readings JOIN 'my_sites.csv' USING (system_id)" \\
          --allow-path my_sites.csv
    """
    import pandas as pd

    from mpvbench.errors import StoreError
    from mpvbench.store import open_store

    path = store_path or default_store_path()
    store = open_store(path, allow_paths=allow_paths)
    _ = store.manifest  # a damaged store is reported before anything else
    if not store.exists:
        raise StoreError(f"{store.path}: no store here (run `mpvbench ingest RAW --store {path}`)")
    df = store.sql(sql)
    if fmt == "csv":
        click.echo(df.to_csv(index=False), nl=False)
    elif fmt == "json":
        click.echo(df.to_json(orient="records", date_format="iso"))
    else:
        with pd.option_context("display.max_columns", None, "display.width", 200):
            if len(df) > max_rows:
                click.echo(df.head(max_rows).to_string(index=False))
                click.echo(f"... {len(df) - max_rows} more rows (use --format csv for all)")
            else:
                click.echo(df.to_string(index=False) if len(df) else "(no rows)")

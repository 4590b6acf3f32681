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


@click.command("check")
@store_option
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def check_command(store_path, as_json):
    """Verify every committed file of the store against its manifest.

    Each file listed in manifest.json must exist with the size and sha256 recorded when it was
    written and end in a readable Parquet footer; then the readings are checked for duplicate
    keys and each ingested file's row accounting. A damaged or missing file is named with the
    command that repairs it. Files of a store written before checksums were kept are listed as
    having none (the next write to the store records them). Exit 1 when anything is damaged.

    \b
    Examples:
      mpvbench check --store store/
      mpvbench check --store store/ --json
    """
    import json

    from mpvbench.errors import StoreError
    from mpvbench.store import open_store
    from mpvbench.store._integrity import repair_command

    path = store_path or default_store_path()
    store = open_store(path)
    manifest = store.manifest  # a damaged manifest is one line
    if not store.exists:
        raise StoreError(f"{store.path}: no store here (run `mpvbench ingest RAW --store {path}`)")
    from mpvbench.store._files import committed_files

    files = sorted(committed_files(manifest))
    problems = store.verify(full=True)
    damaged = [p for p in problems if p.kind != "unrecorded"]
    unrecorded = [p for p in problems if p.kind == "unrecorded"]
    consistency = [] if damaged else [p for p in store.check() if p]
    sources = _ingest_sources(store) if damaged else {}
    size = sum((store.path / rel).stat().st_size for rel in files if (store.path / rel).is_file())
    ok = not damaged and not consistency
    if as_json:
        doc = {
            "store": str(store.path),
            "ok": ok,
            "files_checked": len(files),
            "bytes_checked": size,
            "problems": [
                {
                    "file": p.rel,
                    "table": p.table,
                    "kind": p.kind,
                    "problem": p.problem,
                    "repair": None if p.kind == "unrecorded" else repair_command(p.table, path),
                    "raw_files": sources.get(_ingest_id_of(p.rel), []),
                }
                for p in problems
            ],
            "consistency": consistency,
        }
        click.echo(json.dumps(doc))
    else:
        click.echo(
            f"{store.path}: {len(files)} files ({size / 1e6:.1f} MB) checked: "
            f"{len(files) - len(damaged)} intact, "
            f"{sum(p.kind == 'damaged' for p in damaged)} damaged, "
            f"{sum(p.kind == 'missing' for p in damaged)} missing, "
            f"{len(unrecorded)} without a recorded checksum"
        )
        for p in damaged:
            click.echo(f"{p.kind}: {p.rel}: {p.problem}")
            raw = sources.get(_ingest_id_of(p.rel), [])
            if raw:
                shown = ", ".join(raw[:3]) + (f" and {len(raw) - 3} more" if len(raw) > 3 else "")
                click.echo(f"  written by the ingest of {shown}")
            click.echo(f"  repair: {repair_command(p.table, path)}")
        if unrecorded:
            click.echo(
                f"{len(unrecorded)} files have no recorded checksum (written before mpvbench kept "
                "checksums): they were checked for size and footer only; the next write to the "
                "store records their checksums"
            )
        for line in consistency:
            click.echo(f"inconsistent: {line}")
        if ok:
            click.echo("ok")
    if not ok:
        for p in damaged[:5]:
            click.echo(f"Error: {p.describe(store.path)}", err=True)
        for line in consistency[:5]:
            click.echo(f"Error: {store.path}: {line}", err=True)
        raise SystemExit(1)


def _ingest_id_of(rel: str) -> str:
    """The transaction (ingest) id a store file's name begins with."""
    return rel.rsplit("/", 1)[-1].rsplit("-", 1)[0]


def _ingest_sources(store) -> dict[str, list[str]]:
    """Raw files per ingest id, from the ingests table where it can still be read."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if store.verify(["ingests"]):
        return {}
    out: dict[str, list[str]] = {}
    try:
        for path in store.files("ingests"):  # read directly: other tables may be damaged
            rows = pq.read_table(path, columns=["ingest_id", "path"]).to_pydict()
            for ingest_id, raw in zip(rows["ingest_id"], rows["path"]):
                out.setdefault(str(ingest_id), []).append(str(raw))
    except (pa.ArrowException, OSError):
        return {}
    return {k: sorted(v) for k, v in out.items()}

"""``mpvbench profiles``: a thin layer over :func:`mpvbench.profiles.build_profiles`."""

from __future__ import annotations

import sys

import click

from mpvbench.store.cli import store_option


@click.command("profiles", context_settings={"help_option_names": ["-h", "--help"]})
@store_option
@click.option(
    "--resolution",
    "--freq",
    "resolution",
    default="15min",
    show_default=True,
    help="Interval length (a pandas duration that divides a day: 5min, 15min, 1h).",
)
@click.option(
    "--fill",
    type=click.Choice(["pvlib", "none"]),
    default="pvlib",
    show_default=True,
    help="Gap filling: pvlib clear-sky potential x clear-sky index, or none (resample only).",
)
@click.option(
    "--export",
    "export_path",
    type=click.Path(dir_okay=False),
    help="Also write the profiles to this file (.parquet or .csv).",
)
@click.option("--system", "system_ids", multiple=True, help="Only this system (repeatable).")
@click.option(
    "--ignore-validation",
    is_flag=True,
    help="Build even when the last validation failed its schema or is older than the readings.",
)
@click.option(
    "--lock-timeout",
    type=float,
    default=600.0,
    show_default=True,
    help="Seconds to wait for another writer of the store.",
)
def profiles_command(
    store_path, resolution, fill, export_path, system_ids, ignore_validation, lock_timeout
):
    """Build 15-minute, gap-filled generation profiles into the store.

    Readings flagged by `mpvbench validate` (outage, stuck, spike, ...) are treated as gaps.
    Every value records its source (measured, interpolated, modelled, missing) and, for a
    fill, the flag or gap that caused it. Running it again on the same store changes nothing.
    A store whose last validation failed its schema, or whose readings changed since they were
    validated, is refused: run `mpvbench validate` first (or pass --ignore-validation).

    \b
    Examples:
      mpvbench profiles --store store/
      mpvbench profiles --store store/ --resolution 1h --export profiles.csv
      mpvbench profiles --store store/ --fill none --export measured.parquet
      mpvbench query "SELECT source, count(*) FROM profiles GROUP BY 1" --store store/
    """
    from mpvbench.errors import ConfigError, StoreError
    from mpvbench.profiles import build_profiles, export_profiles, parse_resolution
    from mpvbench.store import default_store_path, open_store

    parse_resolution(resolution)
    if export_path is not None and not export_path.lower().endswith((".parquet", ".csv")):
        raise ConfigError(f"--export: {export_path} must end in .parquet or .csv")
    path = store_path or default_store_path()
    store = open_store(path)
    if not (store.path / "manifest.json").exists():
        raise StoreError(f"{store.path}: no store here (run `mpvbench ingest RAW --store {path}`)")
    build = build_profiles(
        store,
        resolution=resolution,
        fill=fill,
        system_ids=list(system_ids) or None,
        lock_timeout=lock_timeout,
        progress=sys.stderr.isatty(),
        ignore_validation=ignore_validation,
    )
    click.echo(str(build))
    if export_path is not None:
        n = export_profiles(store, export_path, system_ids=list(system_ids) or None)
        click.echo(f"exported {n:,} rows to {export_path}")

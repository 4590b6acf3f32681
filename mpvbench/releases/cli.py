"""``mpvbench download``, ``mpvbench diff`` and ``mpvbench export``."""

from __future__ import annotations

import json
import logging

import click

from mpvbench.store.cli import store_option


class _EchoHandler(logging.Handler):
    """Library warnings (retries, re-downloads) as plain lines on stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        click.echo(f"{record.levelname.lower()}: {record.getMessage()}", err=True)


def _show_warnings(name: str) -> None:
    log = logging.getLogger(name)
    if not any(isinstance(h, _EchoHandler) for h in log.handlers):
        log.addHandler(_EchoHandler(logging.WARNING))
    log.setLevel(logging.WARNING)


@click.command("download")
@click.argument("out_dir", type=click.Path(file_okay=False), required=False)
@click.option(
    "--release",
    "ref",
    default="latest",
    show_default=True,
    help="Release id, date, commit (prefix of 7+ hex digits) or 'latest'.",
)
@click.option(
    "--url",
    "base_url",
    default=None,
    help="Base URL of a mirror: BASE/<commit>/<path>, or a template with {commit}, {id}, {path} "
    "[default: GitHub raw files of KIT-IAI/MPVBench].",
)
@click.option(
    "--allow-unverified",
    is_flag=True,
    help="Fetch files no manifest has a checksum for (an unknown commit, newer files) and write "
    "their checksums to OUT_DIR/<release id>.toml.",
)
@click.option(
    "--retries",
    type=click.IntRange(min=0),
    default=5,
    show_default=True,
    help="Failed requests retried in all, over every file of the run.",
)
@click.option("--list", "list_only", is_flag=True, help="List the known releases and exit.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as one JSON object.")
def download_command(out_dir, ref, base_url, allow_unverified, retries, list_only, as_json):
    """Download an MPVBench release into OUT_DIR, every file checked against its sha256.

    --release latest (the default) is the newest known release; where its manifest lacks
    checksums (files added after the 2024 releases), pass --allow-unverified.
    Files land at OUT_DIR/<path> (e.g. OUT_DIR/data/p_watt.csv). An interrupted download
    resumes where it stopped; files already present and verified are not fetched again.

    \b
    Examples:
      mpvbench download --list
      mpvbench download mpvbench-data --release 2024-08-01
      mpvbench ingest mpvbench-data/data --store store/
      mpvbench download mirror-copy --release b0ad68c --url https://mirror.example.org/MPVBench
      mpvbench download new --release <commit> --allow-unverified
    """
    from mpvbench.releases import DEFAULT_URL, download, load_releases

    if list_only:
        for rel in load_releases():
            state = "verified" if rel.verified else "partly verified"
            click.echo(f"{rel.id}  {rel.commit[:12]}  {len(rel.files)} files  {state}")
        return
    if out_dir is None:
        raise click.UsageError("Missing argument 'OUT_DIR'.")
    _show_warnings("mpvbench.releases")
    report = download(
        out_dir,
        release=ref,
        url=base_url or DEFAULT_URL,
        allow_unverified=allow_unverified,
        retries=retries,
    )
    if as_json:
        click.echo(json.dumps(report.to_dict()))
        return
    for f in report.files:
        check = "sha256 ok" if f.verified else "sha256 not recorded: unverified"
        note = f", resumed at {f.resumed_from} bytes" if f.resumed_from else ""
        click.echo(f"{f.status:10s} {f.path}  ({check}{note})")
    click.echo(
        f"{report.release_id} (commit {report.commit[:12]}): {report.count('downloaded')} "
        f"downloaded, {report.count('present')} already present, in {report.out_dir}"
    )
    if report.manifest_written:
        click.echo(f"checksums written to {report.manifest_written}")


@click.command("diff")
@click.argument("store_a", type=click.Path(file_okay=False))
@click.argument("store_b", type=click.Path(file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the differences as one JSON object.")
@click.option(
    "--tolerance",
    type=click.FloatRange(min=0),
    default=1e-9,
    show_default=True,
    help="Values closer than this are equal [W, Wh, degC].",
)
def diff_command(store_a, store_b, as_json, tolerance):
    """Show what changed from STORE_A to STORE_B: systems, months, values, shifted rows.

    Per system and month (UTC): months added or removed, rows added or removed, values of
    p_w, e_wh and temp_c revised, and rows shifted in time. Both stores are only read.

    \b
    Examples:
      mpvbench ingest release-2024-09-02/data --store store-0902/
      mpvbench ingest release-2024-09-24/data --store store-0924/
      mpvbench diff store-0902/ store-0924/
      mpvbench diff store-0902/ store-0924/ --json
    """
    from mpvbench.releases import diff_stores

    result = diff_stores(store_a, store_b, tolerance=tolerance)
    if as_json:
        click.echo(json.dumps(result.to_dict(), default=str))
    else:
        click.echo(result.summary())


@click.command("export")
@click.option(
    "--datapackage",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Folder for the Frictionless data package (datapackage.json, CSV and Parquet).",
)
@store_option
@click.option("--no-parquet", is_flag=True, help="Write CSV only.")
@click.option(
    "--force",
    is_flag=True,
    help="Write into a folder that holds other files too (files of the package's names are "
    "replaced, nothing else is touched).",
)
def export_command(out_dir, store_path, no_parquet, force):
    """Export the store's profiles and systems as a Frictionless data package.

    Writes profiles.csv and systems.csv (and Parquet copies) with a datapackage.json that
    describes every field with its type and unit, so other tools can read them. Without
    profiles in the store (run `mpvbench profiles` first), the readings are exported instead,
    and the package says so. The folder must be new, empty, or hold a package written by an
    earlier export (which is then replaced); anything else needs --force.

    \b
    Examples:
      mpvbench export --datapackage mpvbench-package/ --store store/
      frictionless validate mpvbench-package/datapackage.json
    """
    from mpvbench.releases import export_datapackage
    from mpvbench.store import default_store_path

    _show_warnings("mpvbench.releases")
    path = export_datapackage(
        store_path or default_store_path(), out_dir, parquet=not no_parquet, force=force
    )
    click.echo(f"wrote {path}")

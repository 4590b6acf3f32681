"""``mpvbench ingest``."""

from __future__ import annotations

import json
import os

import click

from mpvbench.store import default_store_path
from mpvbench.store.cli import store_option


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    lines = ["  ".join(str(h).ljust(w) for h, w in zip(header, widths))]
    lines.append("  ".join("-" * w for w in widths))
    for row in rows:
        lines.append(
            "  ".join(
                str(x).rjust(w) if i else str(x).ljust(w)
                for i, (x, w) in enumerate(zip(row, widths))
            )
        )
    return "\n".join(lines)


@click.command("ingest")
@click.argument("raw_path", type=click.Path(exists=True, file_okay=True, dir_okay=True))
@store_option
@click.option(
    "--format",
    "fmt",
    metavar="NAME",
    help="Force one reader for every data file (e.g. shelly-gen2, generic-csv).",
)
@click.option(
    "--tz",
    metavar="TZ",
    help="Time zone of naive local stamps (IANA name, or e.g. Etc/GMT-1 for UTC+01:00).",
)
@click.option(
    "--systems",
    "systems_file",
    type=click.Path(exists=True, dir_okay=False),
    help="A systems.toml [default: RAW_PATH/systems.toml].",
)
@click.option(
    "--lock-timeout",
    type=float,
    default=600.0,
    show_default=True,
    help="Seconds to wait while another ingest holds the store.",
)
@click.option(
    "--workers",
    type=click.IntRange(1),
    default=None,
    help="Processes parsing files in parallel [default: up to 2, the CPUs available; "
    "used when there are 64 MB or more to read].",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
@click.option(
    "--strict",
    is_flag=True,
    help="Exit 1 also when a file lost more than 1 % of its rows to quarantine or to "
    "duplicates of its own rows.",
)
@click.option(
    "--progress/--no-progress",
    default=None,
    help="Progress bar [default: when stderr is a terminal].",
)
def ingest_command(
    raw_path, store_path, fmt, tz, systems_file, lock_timeout, workers, as_json, strict, progress
):
    """Read smart-plug logs and MPVBench releases under RAW_PATH into the store.

    Every supported file is detected by its content (myStrom, Shelly Gen1/Gen2, Tasmota,
    Home Assistant history.csv, Shelly EM em_data.csv, MPVBench release CSVs and metadata,
    generic CSV via systems.toml). Running it again adds nothing; a killed ingest leaves the
    store as it was. Every file ends as ingested, already ingested, failed or skipped (hidden,
    not a regular file, documentation), each named with its reason; a file that lost more than
    1 % of its rows (quarantined, or exact duplicates of its own rows) is named with a warning
    and its top reasons. It ends with one line per system (readings, share rejected) and a line
    naming what happened.

    Exit code: 0 when every data file was read; 1 when a file that looks like data failed (the
    others are still ingested), when nothing at all was ingested, or, with --strict, when a
    file lost more than 1 % of its rows.

    \b
    Examples:
      mpvbench ingest raw/ --store store/
      mpvbench ingest raw/ --strict              # fail on a file that lost rows
      mpvbench ingest ../shared/datasets/mpvbench-2024-08/data --tz Etc/GMT-1
      mpvbench ingest raw/ --json | jq .summary
    """
    from mpvbench.ingest.pipeline import ingest

    report = ingest(
        raw_path,
        store=store_path or default_store_path(),
        format=fmt,
        tz=tz,
        systems_file=systems_file,
        lock_timeout=lock_timeout,
        progress=progress,
        workers=workers or min(2, os.cpu_count() or 1),
        on_wait=lambda message: click.echo(message, err=True),
    )
    if as_json:
        click.echo(json.dumps(report.to_dict(), default=str))
    else:
        _print_report(report)
    for f in report.lossy:
        click.echo(f"Warning: {f.path}: {_loss_line(f)}", err=True)
        _print_hint(f)
    for f in report.failed:
        click.echo(f"Error: {f.path}: {f.message}", err=True)
        _print_hint(f)
    for s in report.system_summaries:
        if s.warning is not None and s.system_id is not None:
            click.echo(f"Warning: system {s.system_id}: {s.warning}", err=True)
    code = report.exit_code(strict=strict)
    outcome = report.outcome()
    if code and report.no_data:
        click.echo(f"Error: {raw_path}: {outcome}", err=True)
    elif code and strict and report.lossy and report.ok:
        click.echo(f"Error: {outcome} (--strict)", err=True)
    elif not as_json:
        click.echo(outcome)
    if code:
        raise SystemExit(code)


def _loss_line(f) -> str:
    from mpvbench.ingest._fates import loss_message

    return loss_message(f.loss)


def _print_hint(f) -> None:
    if f.hint:
        click.echo("  to give it a system, add to systems.toml:", err=True)
        for line in f.hint.splitlines():
            click.echo(f"    {line}", err=True)


def _print_report(report) -> None:
    data = [f for f in report.files if f.status in ("ingested", "failed") and f.format]
    if data:
        rows = [
            [
                f.path,
                f.format or "-",
                f.status,
                f.rows_read,
                f.rows_accepted,
                f.rows_quarantined,
                f.rows_duplicate,
                f.rows_skipped,
                f"{f.loss['share']:.1%}" if f.loss else "",
            ]
            for f in data
        ]
        click.echo(
            _table(
                rows,
                [
                    "file",
                    "format",
                    "status",
                    "read",
                    "accepted",
                    "quarantined",
                    "duplicates",
                    "skipped",
                    "lost",
                ],
            )
        )
        click.echo()
    others = [f for f in report.files if f.status in ("skipped", "already_ingested")]
    if others:
        click.echo(
            _table(
                [[f.path, f.status, f.message or ""] for f in others],
                ["file", "status", "reason"],
            )
        )
        click.echo()
    s = report.to_dict()["summary"]
    click.echo(
        f"files: {s['files_ingested']} ingested, {s['files_already_ingested']} already "
        f"ingested, {s['files_failed']} failed, {s['files_skipped']} skipped"
    )
    click.echo(
        f"rows: {s['rows_read']} read, {s['rows_accepted']} accepted, "
        f"{s['rows_quarantined']} quarantined, {s['rows_duplicate']} exact duplicates, "
        f"{s['rows_skipped']} skipped as not-data"
        + (
            f" ({s['rows_combined']} accepted as samples of a polled device's interval)"
            if s["rows_combined"]
            else ""
        )
    )
    if report.system_summaries:
        click.echo()
        rows = []
        for sy in report.system_summaries:
            share = sy.share_rejected
            rows.append(
                [
                    sy.system_id if sy.system_id is not None else "(no system)",
                    f"{sy.readings:,}",
                    f"{sy.added:,}",
                    f"{sy.rejected:,}",
                    "-" if share is None else f"{share:.1%}",
                    sy.warning or "",
                ]
            )
        click.echo(
            _table(rows, ["system", "readings", "added", "rejected", "rejected %", "warning"])
        )
        click.echo()
    click.echo(
        f"systems in store: {s['systems']}   store: {report.store}   ({report.seconds:.1f} s)"
    )

"""``mpvbench sample``: write the synthetic raw dataset."""

from __future__ import annotations

import click

from mpvbench.sample import generate_sample


@click.command(
    "sample",
    context_settings={"help_option_names": ["-h", "--help"]},
    short_help="Write a synthetic raw dataset with injected faults and an answer key.",
)
@click.argument("out_dir", type=click.Path(file_okay=False, writable=True))
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Seed of every random draw; the same seed gives the same bytes.",
)
@click.option(
    "--days",
    type=click.IntRange(7, 366),
    default=14,
    show_default=True,
    help="Number of local days to simulate.",
)
@click.option(
    "--start",
    default="2024-03-25",
    show_default=True,
    help="First local day (Europe/Berlin); the default period spans the 2024-03-31 DST change.",
)
@click.option(
    "--force",
    is_flag=True,
    help="Write into a non-empty OUT_DIR (files of a previous sample there are replaced).",
)
def sample_command(out_dir: str, seed: int, days: int, start: str, force: bool) -> None:
    """Write a realistic synthetic raw dataset of balcony PV smart-plug logs to OUT_DIR.

    Eleven systems at two sites, logged in seven raw formats (MPVBench wide CSV with Markdown
    metadata, myStrom JSON and CSV, Shelly Gen1 and Gen2, Tasmota, Home Assistant), produced with
    pvlib clear-sky physics and a seeded cloud model, with injected faults (outage days, gaps,
    duplicate and corrupt lines, a DST change, a stuck value, a clock jump) and ordinary
    recordings (inverters that clip, a Shelly plug polled every 30 s, meters that count
    generation as negative, counter resets) listed in OUT_DIR/answer_key.json with the true
    daily energy of each system, plus OUT_DIR/systems.toml and OUT_DIR/README.md.

    \b
    Example:
      mpvbench sample raw/ --seed 42
      mpvbench ingest raw/ --store store/
    """
    summary = generate_sample(out_dir, seed=seed, start=start, days=days, overwrite=force)
    click.echo(str(summary))

"""``mpvbench report``: a thin layer over :func:`mpvbench.report.build_report`."""

from __future__ import annotations

import click


@click.command("report", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("results_dir", type=click.Path(file_okay=False))
@click.option(
    "--out",
    type=click.Path(dir_okay=False),
    help="HTML file to write [default: RESULTS_DIR/report.html].",
)
@click.option(
    "--max-heatmaps",
    type=click.IntRange(min=0),
    default=6,
    show_default=True,
    help="Voltage heat maps for at most this many scenarios.",
)
def report_command(results_dir, out, max_heatmaps):
    """Write an HTML report (figures as embedded PNG) of a results folder.

    RESULTS_DIR is a folder written by `mpvbench simulate`. The page has a metrics table, the
    MPV data sources, the paper's figures where the study swept their parameters (Fig. 4: beta,
    Fig. 5: qcontrol.mode, Fig. 6: strategy) and voltage heat maps per bus and step. Prints the
    path of the page.

    \b
    Examples:
      mpvbench simulate --case 2 --out results/case2
      mpvbench report results/case2
      mpvbench report results/case2 --out case2.html --max-heatmaps 2
    """
    from mpvbench.report import build_report

    path = build_report(results_dir, out, max_heatmaps=max_heatmaps)
    click.echo(str(path))

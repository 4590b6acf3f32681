"""``mpvbench report``: a thin layer over :func:`mpvbench.report.build_report` and
:func:`mpvbench.report.build_comparison`."""

from __future__ import annotations

import click


@click.command("report", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("results_dir", type=click.Path(file_okay=False))
@click.argument("other_dir", required=False, type=click.Path(file_okay=False))
@click.option(
    "--compare",
    "compare_dir",
    metavar="OTHER_DIR",
    type=click.Path(file_okay=False),
    help="Put RESULTS_DIR and this results folder side by side (same as a second folder).",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False),
    help="HTML file to write [default: RESULTS_DIR/report.html; with two folders "
    "RESULTS_DIR/compare-<name of the other folder>.html].",
)
@click.option(
    "--max-heatmaps",
    type=click.IntRange(min=0),
    default=6,
    show_default=True,
    help="Voltage heat maps for at most this many scenarios.",
)
def report_command(results_dir, other_dir, compare_dir, out, max_heatmaps):
    """Write an HTML report (figures as embedded PNG) of a results folder, or compare two.

    RESULTS_DIR is a folder written by `mpvbench simulate`. The page has a metrics table, the
    MPV data sources, the paper's figures where the study swept their parameters (Fig. 4: beta,
    Fig. 5: qcontrol.mode, Fig. 6: strategy) and voltage heat maps per bus and step. Prints the
    path of the page.

    With a second folder (OTHER_DIR or --compare), typically a re-run of the study on a newer
    store (`mpvbench simulate --rerun`), the page puts the two runs side by side instead: the
    data of each (store, release ids, profiles hash), every metric of every scenario in both
    runs with difference and relative change, and the paper's metrics per scenario in a figure.

    \b
    Examples:
      mpvbench simulate --case 2 --out results/case2
      mpvbench report results/case2
      mpvbench report results/case2 --out case2.html --max-heatmaps 2
      mpvbench simulate --rerun results/demo --store store-2024-09 --out results/demo-2024-09
      mpvbench report results/demo --compare results/demo-2024-09
    """
    from mpvbench.report import build_comparison, build_report

    if other_dir is not None and compare_dir is not None and other_dir != compare_dir:
        raise click.UsageError("give the other results folder once: OTHER_DIR or --compare")
    other = other_dir or compare_dir
    if other is not None:
        path = build_comparison(results_dir, other, out)
    else:
        path = build_report(results_dir, out, max_heatmaps=max_heatmaps)
    click.echo(str(path))

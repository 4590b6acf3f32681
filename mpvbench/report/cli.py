"""``mpvbench report``: a thin layer over :func:`mpvbench.report.build_report` and
:func:`mpvbench.report.build_comparison`."""

from __future__ import annotations

import logging

import click


class _NoteHandler(logging.Handler):
    """The library's notes (a baseline being computed, a warning) as lines on stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        prefix = "Warning: " if record.levelno >= logging.WARNING else "Note: "
        click.echo(prefix + record.getMessage(), err=True)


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
    "--baseline",
    type=click.Choice(["auto", "existing", "none"]),
    default="auto",
    show_default=True,
    help="The beta = 0 baseline the MPVs are measured against: auto = run it when the study "
    "has none (once, into RESULTS_DIR/baseline-beta0/), existing = only what is there, none = "
    "no baseline.",
)
@click.option(
    "--max-figures",
    "--max-heatmaps",
    "max_figures",
    type=click.IntRange(min=0),
    default=6,
    show_default=True,
    help="Feeder voltage profiles and heat maps for at most this many scenarios.",
)
def report_command(results_dir, other_dir, compare_dir, out, baseline, max_figures):
    """Write an HTML report (figures as embedded PNG) of a results folder, or compare two.

    RESULTS_DIR is a folder written by `mpvbench simulate`. The first screen answers the
    planner's question per scenario, against the same scenario without MPVs (beta = 0): the
    MPVs and batteries, and pass/fail with the bus, line or time where it binds for the EN 50160
    band (0.90-1.10 pu), the MPVs' voltage rise (VDE-AR-N 4105, 3 %), line and transformer
    loading (100 %), reverse flow at the transformer and the losses. When the study has no
    scenarios without MPVs, the baseline is computed once into RESULTS_DIR/baseline-beta0/ and
    reused by the next report. Then: the voltage along each feeder against the distance from
    the transformer, heat maps of the bus voltages and of the MPVs' rise, a metrics table, the
    MPV data sources and the paper's figures where the study swept their parameters (Fig. 4:
    beta, Fig. 5: qcontrol.mode, Fig. 6: strategy). Prints the path of the page.

    With a second folder (OTHER_DIR or --compare), typically a re-run of the study on a newer
    store (`mpvbench simulate --rerun`), the page puts the two runs side by side instead: the
    data of each (store, release ids, profiles hash), every metric of every scenario in both
    runs with difference and relative change, and the paper's metrics per scenario in a figure.

    \b
    Examples:
      mpvbench simulate --case 2 --out results/case2
      mpvbench report results/case2
      mpvbench report results/case2 --out case2.html --max-figures 2
      mpvbench report results/case1 --baseline existing
      mpvbench simulate --rerun results/demo --store store-2024-09 --out results/demo-2024-09
      mpvbench report results/demo --compare results/demo-2024-09
    """
    from mpvbench.report import build_comparison, build_report

    if other_dir is not None and compare_dir is not None and other_dir != compare_dir:
        raise click.UsageError("give the other results folder once: OTHER_DIR or --compare")
    other = other_dir or compare_dir
    handler = _NoteHandler(level=logging.INFO)
    names = ("mpvbench.report", "mpvbench.simulate.baseline")
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(logging.INFO)
    try:
        if other is not None:
            path = build_comparison(results_dir, other, out)
        else:
            path = build_report(
                results_dir, out, max_figures=max_figures, baseline=baseline, progress=None
            )
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.removeHandler(handler)
            lg.setLevel(level)
    click.echo(str(path))

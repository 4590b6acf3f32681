"""Build the six-grid hosting-capacity tables of docs/hosting-capacity.md from real searches.

    .venv/bin/python scripts/hosting_capacity_table.py                 # runs what is missing
    .venv/bin/python scripts/hosting_capacity_table.py --rerun         # runs everything again
    .venv/bin/python scripts/hosting_capacity_table.py --placements 20 --rerun

Every SimBench LV grid in configuration 2 (``1-LV-*--2-sw``) is searched with Q(V) and without Q
control, twice: in beta with today's MPVs (gamma1 = 800 W, gamma2 = 2000 Wp), and in gamma1 at
beta = 100 % with gamma2 = 10 000 Wp (so that the inverter limit, not the modules, sets the power:
the largest inverter limit every household could have), both from
:func:`mpvbench.simulate.hosting.default_scenario` otherwise (the clear summer day, 96 steps,
batteries idle). Each search is saved as JSON under ``--work`` (default
``hosting-capacity-runs/``) and reused when present; the tables between the markers of
docs/hosting-capacity.md are replaced, and the figures the document shows (:data:`FIGURES`) are
written to docs/hosting-capacity/.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import os
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mpvbench import __version__  # noqa: E402
from mpvbench.simulate.config import QControlConfig  # noqa: E402
from mpvbench.simulate.grids import SIMBENCH_LV_GRIDS, load_grid  # noqa: E402
from mpvbench.simulate.hosting import (  # noqa: E402
    CRITERIA,
    CRITERION_LABELS,
    default_scenario,
    format_value,
    hosting_capacity,
    write_atomic,
)

DOC = REPO / "docs" / "hosting-capacity.md"
FIG_DIR = REPO / "docs" / "hosting-capacity"
BEGIN = "<!-- hosting-capacity-table:begin -->"
END = "<!-- hosting-capacity-table:end -->"
GRIDS = tuple(f"{g}--2-sw" for g in SIMBENCH_LV_GRIDS)
QMODES = ("qv", "none")
#: the two searches of every grid and Q mode
SEARCHES = {
    "beta": {"param": "beta", "changes": {}},
    "gamma1": {"param": "gamma1", "changes": {"gamma2_wp": 10_000.0}, "max_value": 10_000.0},
    "beta-3kw": {"param": "beta", "changes": {"gamma1_w": 3000.0, "gamma2_wp": 6000.0}},
}
#: the searches whose figures the document shows (grid, Q mode, search)
FIGURES = {
    ("1-LV-rural2--2-sw", "none", "beta-3kw"),
    ("1-LV-rural2--2-sw", "qv", "gamma1"),
}


def _run(grid: str, qmode: str, search: str, placements: int, seed: int, work: Path) -> dict:
    path = work / f"{grid}_{qmode}_{search}.json"
    if path.is_file():
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc["placements"] == placements and doc["seed"] == seed:
            return doc
    spec = SEARCHES[search]
    base = default_scenario(grid)
    base = dataclasses.replace(base, qcontrol=QControlConfig(mode=qmode), **spec["changes"])
    t0 = time.perf_counter()
    result = hosting_capacity(
        scenario=base,
        param=spec["param"],
        placements=placements,
        seed=seed,
        max_value=spec.get("max_value"),
        progress=lambda line: print(f"  {line}", file=sys.stderr, flush=True),
    )
    doc = result.to_dict()
    doc["wall_seconds"] = time.perf_counter() - t0
    if (grid, qmode, search) in FIGURES:
        FIG_DIR.mkdir(parents=True, exist_ok=True)
        write_atomic(FIG_DIR / f"{grid}-{qmode}-{search}.png", result.figure_png())
    work.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(doc, indent=1).encode("utf-8"))
    return doc


def _load_seconds(grid: str) -> float:
    """Wall time of the grid's first load in this process (SimBench's CSV files, read once)."""
    t0 = time.perf_counter()
    load_grid(grid)
    return time.perf_counter() - t0


def _cell(doc: dict, crit: str) -> str:
    row = next(r for r in doc["summary"] if r["criterion"] == crit)
    param, n_load = doc["param"], doc["n_load_buses"]
    n = row["n_placements"]
    if row["n_violated_without_mpvs"] == n:
        return "violated without MPVs"
    if row["median"] is None:
        return "-"

    def value(key: str) -> str:
        return format_value(param, row[key], lower_bound=row[f"{key}_lower_bound"])

    text = value("median")
    if row["p5"] != row["p95"]:
        text += f" ({value('p5')} - {value('p95')})"
    extra = []
    if row["n_violated_without_mpvs"]:
        extra.append(f"{row['n_violated_without_mpvs']} violated without MPVs")
    if row["n_not_monotone"]:
        extra.append(f"{row['n_not_monotone']} not monotone")
    if extra:
        text += " [" + ", ".join(extra) + "]"
    if param == "beta" and row["median"] is not None and not row["median_lower_bound"]:
        text += f", {round(row['median'] * n_load)} MPVs"
    return text


def _margin(doc: dict, crit: str) -> str:
    row = next(r for r in doc["summary"] if r["criterion"] == crit)
    value = row.get("at_capacity_median")
    if value is None:
        return "-"
    return f"{value:.3f} pu" if crit in ("en50160", "vde4105") else f"{value:.0f} %"


def _binding(doc: dict) -> str:
    row = next(r for r in doc["summary"] if r["criterion"] == "all")
    parts = []
    for r in doc["summary"]:
        if r["criterion"] != "all" and r["n_binding"]:
            parts.append(f"{r['criterion']} {r['n_binding']}")
    element = row["binding_element"] or "-"
    return (", ".join(parts) or "none") + f"; {element}"


def _table(docs: dict, search: str, loads: dict) -> list[str]:
    header = ["grid", "Q control", *[CRITERION_LABELS[c] for c in CRITERIA], "all criteria"]
    lines = []
    if search.startswith("beta"):
        header += ["worst at the capacity (EN 50160 / rise / line / trafo)"]
    header += ["binding (placements); element", "runs", "time [s]"]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * len(header))
    for grid in GRIDS:
        for qmode in QMODES:
            doc = docs[(grid, qmode, search)]
            cells = [f"`{grid}`", "Q(V)" if qmode == "qv" else "none"]
            cells += [_cell(doc, c) for c in (*CRITERIA, "all")]
            if search.startswith("beta"):
                cells.append(" / ".join(_margin(doc, c) for c in CRITERIA))
            cells += [_binding(doc), str(doc["evaluations"]), f"{doc['wall_seconds']:.1f}"]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--placements", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=REPO / "hosting-capacity-runs")
    parser.add_argument("--rerun", action="store_true", help="ignore saved searches")
    args = parser.parse_args(argv)
    if args.rerun and args.work.is_dir():
        for old in args.work.glob("*.json"):
            old.unlink()
    docs: dict = {}
    loads: dict = {}
    t_all = time.perf_counter()
    for grid in GRIDS:
        loads[grid] = _load_seconds(grid)
        print(f"{grid}: grid loaded in {loads[grid]:.1f} s", file=sys.stderr, flush=True)
        for qmode in QMODES:
            for search in SEARCHES:
                print(f"{grid}, {qmode}, {search}", file=sys.stderr, flush=True)
                docs[(grid, qmode, search)] = _run(
                    grid, qmode, search, args.placements, args.seed, args.work
                )
    total = time.perf_counter() - t_all
    any_doc = next(iter(docs.values()))
    scen = any_doc["scenario"]
    runs = sum(d["evaluations"] for d in docs.values())
    search_s = sum(d["wall_seconds"] for d in docs.values())
    load_text = ", ".join(
        f"{g.split('--')[0].removeprefix('1-LV-')} {s:.0f} s" for g, s in loads.items()
    )
    out = [
        BEGIN,
        "",
        f"Generated by `.venv/bin/python scripts/hosting_capacity_table.py --placements "
        f"{args.placements}` (mpvbench {__version__}, {dt.date.today().isoformat()}, Python "
        f"{platform.python_version()}, {os.cpu_count()} cores shared with other work, so the "
        f"times are those of a busy machine). {args.placements} placements per search (seed "
        f"{args.seed}); {len(docs)} searches, {runs} power-flow runs of {scen['n_steps']} steps, "
        f"{search_s:.0f} s of searching; the grids' first load (SimBench CSV files, once per "
        f"process, not in the times below): {load_text}. Window: {scen['n_steps']} steps from "
        f"{scen['start']} (the case studies' clear summer day), strategy `{scen['strategy']}` "
        "(batteries idle), PV at every BES bus (the paper's rule), SimBench PV profiles for the MPVs, "
        "existing violations `strict`. A cell gives the median over the placements and, in "
        "brackets, the 5th - 95th percentile (one value where they agree); `>=` (gamma) and "
        "'no limit up to 100 %' (beta) mark a value "
        "at the end of the range with no violation there (a lower bound). Percentiles are "
        "empirical quantiles (attained values): with 10 placements the 5th percentile is the "
        "smallest capacity, the median the 5th smallest, the 95th the largest.",
        "",
        "**beta** with today's MPVs (gamma1 = 800 W, gamma2 = 2000 Wp); beta in % of the load "
        "buses (one MPV each), with the number of MPVs; *worst at the capacity*: the medians of "
        "the bus voltage nearest the band, the largest voltage rise the MPVs cause, the highest "
        "line and transformer loading at the capacity (at beta = 100 % where it is not reached):",
        "",
        *_table(docs, "beta", loads),
        "",
        "**gamma1** (the microinverter limit every household's MPV could have) at beta = 100 % "
        "with gamma2 = 10 000 Wp (so that the inverter limit sets the power), searched from 0 to "
        "10 000 W in steps of 10 W:",
        "",
        *_table(docs, "gamma1", loads),
        "",
        "**beta** with larger plug-in systems, gamma1 = 3000 W and gamma2 = 6000 Wp, where the "
        "limits fall inside the range and the placements differ (which load buses get one):",
        "",
        *_table(docs, "beta-3kw", loads),
        "",
        f"Total wall time of the script: {total:.0f} s.",
        "",
        END,
    ]
    text = DOC.read_text(encoding="utf-8")
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{DOC}: the markers {BEGIN} ... {END} are missing")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    write_atomic(DOC, (head + "\n".join(out) + tail).encode("utf-8"))
    print(f"wrote {DOC}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

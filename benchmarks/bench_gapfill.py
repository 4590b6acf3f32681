"""Gap-filling benchmark on the real MPVBench release: hide measured days, fill them, compare.

Reads the release from ``../shared/datasets/mpvbench-2024-08/data`` (or ``--release``) into a
temporary store; runs ``mpvbench.validate.validate_store`` first where that stage is installed,
so that flagged readings are gaps. Then, for one system (``--system``, default ``1b``):

1. its **fully measured days** (local days at UTC+01:00, the release's clock): every 15-minute
   interval measured, nothing flagged, and no zero reading while the clear-sky potential is
   above a fifth of the rating (an outage that no flag caught);
2. ``--blocks`` blocks of three consecutive such days (seeded choice, blocks at least five days
   apart) are hidden, and filled
   - by mpvbench **with** the same-site systems available (potential x their clear-sky index),
   - by mpvbench **without** them, the systems at other sites within ``NEIGHBOUR_MAX_KM``
     available (potential x a neighbour's index where it reproduced the system better than its
     own measurements around the gap do, else x the system's own index),
   - by mpvbench from the system's **own measurements only** (no other system at all),
   - by **linear interpolation** of the power across the hidden time (pandas ``interpolate``),
   - by **zero filling**;
   - and, for context, by **persistence**: the same time of day on the nearest visible days
     before and after (a stronger naive baseline than the two the issue names);
3. one contiguous block of ``--week-days`` fully measured days (whole weeks) is hidden and
   filled with the same-site systems (without them such a gap stays ``missing``);

and prints, per method, the daily-energy MAPE (mean of |filled - true| / true over the hidden
days), the energy bias (sum filled / sum true - 1) and WAPE (sum |error| / sum true). Usage::

    python benchmarks/bench_gapfill.py [--system 1b] [--blocks 8] [--seed 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

import mpvbench
from mpvbench.ingest import ingest
from mpvbench.profiles import fill_systems, potential_ac_w, resample_system
from mpvbench.profiles._potential import PotentialSystem

RELEASE = Path(__file__).resolve().parents[1] / ".." / "shared" / "datasets" / "mpvbench-2024-08"
LOCAL = "Etc/GMT-1"  # the release's clock (docs/formats.md)
RES_S = 900.0
BLOCK_DAYS = 3
MIN_BLOCK_DISTANCE_DAYS = 5
#: a daylight interval above this share of the rating that reads 0 W is an uncaught outage
ZERO_POTENTIAL_SHARE = 0.2


def _intervals(store, flags: pd.DataFrame | None) -> dict:
    out = {}
    for sid in store.sql("SELECT DISTINCT system_id FROM readings ORDER BY 1")["system_id"]:
        readings = store.readings(
            system_ids=[sid], columns=["system_id", "ts", "p_w", "e_wh", "interval_s"]
        )
        out[sid] = resample_system(readings, system_id=sid, resolution_s=RES_S, flags=flags)
    return out


def _local_days(starts_ns: np.ndarray) -> np.ndarray:
    idx = pd.DatetimeIndex(starts_ns, tz="UTC").tz_convert(LOCAL)
    return np.asarray(idx.strftime("%Y-%m-%d"))


def _fully_measured_days(iv, systems: pd.DataFrame) -> list[str]:
    row = systems.set_index("system_id").loc[iv.system_id].to_dict() | {"system_id": iv.system_id}
    ps = PotentialSystem.from_row(row)
    pot = potential_ac_w(ps, pd.DatetimeIndex(iv.starts_ns, tz="UTC"), RES_S)
    full = iv.covered_s >= RES_S - 1e-6
    flagged = iv.reason != "gap"
    p = np.where(full, iv.e_wh / (RES_S / 3600.0), np.nan)
    suspicious = (pot >= ZERO_POTENTIAL_SHARE * ps.ac_power_w) & (p <= 0.0)
    bad = ~full | flagged | suspicious
    days = _local_days(iv.starts_ns)
    frame = pd.DataFrame({"day": days, "bad": bad})
    per_day = frame.groupby("day")["bad"].agg(["any", "size"])
    good = per_day[(~per_day["any"]) & (per_day["size"] == 86400 // RES_S)]
    return sorted(good.index)


def _choose_blocks(days: list[str], n_blocks: int, rng: np.random.Generator) -> list[str]:
    dates = pd.to_datetime(days)
    have = set(dates)
    starts = [d for d in dates if all(d + pd.Timedelta(days=j) in have for j in range(BLOCK_DAYS))]
    chosen: list[pd.Timestamp] = []
    for i in rng.permutation(len(starts)):
        block = [starts[i] + pd.Timedelta(days=j) for j in range(BLOCK_DAYS)]
        if all(abs((a - b).days) >= MIN_BLOCK_DISTANCE_DAYS for a in block for b in chosen):
            chosen.extend(block)
        if len(chosen) >= n_blocks * BLOCK_DAYS:
            break
    return sorted(d.strftime("%Y-%m-%d") for d in chosen)


def _longest_run(days: list[str], length: int) -> list[str]:
    dates = pd.to_datetime(days)
    have = set(dates)
    for d in dates:
        run = [d + pd.Timedelta(days=j) for j in range(length)]
        if all(x in have for x in run):
            return [x.strftime("%Y-%m-%d") for x in run]
    return []


def _hide(iv, hidden_days: list[str]):
    mask = np.isin(_local_days(iv.starts_ns), hidden_days)
    hidden = dataclasses.replace(
        iv,
        e_wh=np.where(mask, 0.0, iv.e_wh),
        covered_s=np.where(mask, 0.0, iv.covered_s),
    )
    return hidden, mask


def _score(name: str, est: pd.Series, truth: pd.Series) -> dict:
    """Scores over the days the method filled (a day left missing is counted apart)."""
    est = est.reindex(truth.index)
    ok = est.notna()
    err = est[ok] - truth[ok]
    nan = float("nan")
    return {
        "method": name,
        "days": int(truth.size),
        "mape_percent": float((err.abs() / truth[ok]).mean() * 100.0) if ok.any() else nan,
        "bias_percent": float((est[ok].sum() / truth[ok].sum() - 1.0) * 100.0) if ok.any() else nan,
        "wape_percent": float(err.abs().sum() / truth[ok].sum() * 100.0) if ok.any() else nan,
        "unfilled_days": int((~ok).sum()),
    }


def _nearest_days(e_wh: np.ndarray, mask: np.ndarray, per_day: int) -> np.ndarray:
    """Persistence baseline: each hidden interval takes the mean of the same time on the
    nearest visible day before and after (up to a week away)."""
    visible = pd.Series(np.where(mask, np.nan, e_wh))
    before = after = pd.Series(np.nan, index=visible.index)
    for k in range(1, 8):
        before = before.fillna(visible.shift(k * per_day))
        after = after.fillna(visible.shift(-k * per_day))
    guess = pd.concat([before, after], axis=1).mean(axis=1).to_numpy()
    return np.where(mask, guess, e_wh)


def _daily(e_wh: np.ndarray, starts_ns: np.ndarray, mask: np.ndarray) -> pd.Series:
    days = _local_days(starts_ns)[mask]
    return pd.Series(e_wh[mask], index=days).groupby(level=0).sum(min_count=96)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--release", type=Path, default=RELEASE)
    parser.add_argument("--system", default="1b")
    parser.add_argument("--blocks", type=int, default=8)
    parser.add_argument("--week-days", type=int, default=21)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    data = args.release / "data"
    if not (data / "p_watt.csv").is_file():
        raise SystemExit(f"MPVBench release not found at {args.release}")
    with tempfile.TemporaryDirectory(prefix="mpvbench-bench-gapfill-") as tmp:
        store = mpvbench.open_store(Path(tmp) / "store")
        ingest(data, store=store, progress=False)
        try:
            from mpvbench.validate import validate_store
        except ImportError:
            validate_store = None
        if validate_store is not None:
            validate_store(store)
        flags = store.table("flags")
        print(
            f"flags: {len(flags)} periods"
            + ("" if len(flags) else " (no validation stage: readings alone)")
        )
        systems = store.systems()
        intervals = _intervals(store, flags if len(flags) else None)
    target = intervals[args.system]
    site = systems.set_index("system_id").loc[args.system, "site"]
    siblings = [s for s in systems.loc[systems["site"] == site, "system_id"] if s != args.system]
    elsewhere = [s for s in systems.loc[systems["site"] != site, "system_id"]]
    good = _fully_measured_days(target, systems)
    hidden_days = _choose_blocks(good, args.blocks, np.random.default_rng(args.seed))
    print(
        f"system {args.system} (site {site}, same-site systems: {', '.join(siblings) or 'none'}; "
        f"at other sites: {', '.join(elsewhere) or 'none'}): "
        f"{len(good)} fully measured days; hidden: {len(hidden_days)} days in blocks of "
        f"{BLOCK_DAYS}: {', '.join(hidden_days)}"
    )
    hidden, mask = _hide(target, hidden_days)
    truth = _daily(target.e_wh, target.starts_ns, mask)
    rows = []
    methods = (
        ("mpvbench, same-site", siblings),
        ("mpvbench, no same-site", elsewhere),
        ("mpvbench, own only", []),
    )
    for name, others in methods:
        prof = fill_systems([hidden, *(intervals[s] for s in others)], systems, resolution_s=RES_S)
        prof = prof[prof["system_id"] == args.system]
        rows.append(_score(name, _daily(prof["e_wh"].to_numpy(), target.starts_ns, mask), truth))
    p = pd.Series(
        np.where(mask, np.nan, target.e_wh / (RES_S / 3600.0)),
        index=pd.DatetimeIndex(target.starts_ns, tz="UTC"),
    )
    linear = p.interpolate(method="time", limit_area="inside").to_numpy() * RES_S / 3600.0
    rows.append(_score("linear interpolation", _daily(linear, target.starts_ns, mask), truth))
    near = _nearest_days(target.e_wh, mask, int(86400 // RES_S))
    rows.append(_score("nearest days (persistence)", _daily(near, target.starts_ns, mask), truth))
    zeros = np.where(mask, 0.0, target.e_wh)
    rows.append(_score("zero filling", _daily(zeros, target.starts_ns, mask), truth))
    table = pd.DataFrame(rows)
    print(table.to_string(index=False, float_format=lambda x: f"{x:.1f}"))

    week = _longest_run(good, args.week_days)
    if week:
        hidden_w, mask_w = _hide(target, week)
        truth_w = _daily(target.e_wh, target.starts_ns, mask_w)
        out = []
        for name, others in methods:
            prof = fill_systems(
                [hidden_w, *(intervals[s] for s in others)], systems, resolution_s=RES_S
            )
            prof = prof[prof["system_id"] == args.system]
            out.append(
                _score(name, _daily(prof["e_wh"].to_numpy(), target.starts_ns, mask_w), truth_w)
            )
        print(f"\none gap of {len(week)} consecutive days ({week[0]} to {week[-1]}):")
        print(pd.DataFrame(out).to_string(index=False, float_format=lambda x: f"{x:.1f}"))
    print(
        "\naims: MAPE <= 15 % with a same-site system, <= 35 % without, better than both "
        "baselines; a gap longer than 3 days without a same-site system stays missing "
        "(neighbours at other sites included)"
    )


if __name__ == "__main__":
    main()

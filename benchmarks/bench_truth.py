"""Truth benchmark: the profiles' daily energy against the sample's answer key, beside ``main``.

``mpvbench sample`` (this checkout's generator, with its ordinary-recording cases) writes the
raw logs and the answer key, which holds the true AC energy of every system and local day and
the true energy of every quarter-hour around each logger gap. Then, in the same run and each
in its own child process (so that peak memory, ru_maxrss, is its own), two versions of the
code run the same pipeline on the same files — ingest, validate, profiles:

* **this checkout** (the Python running this script);
* **main**: another checkout's own interpreter (``--main DIR``: ``DIR/.venv/bin/python``, run
  from ``DIR`` so that it imports its own ``mpvbench``).

Per case, the mean absolute error of the profiles' daily energy against the truth, in Wh and as
a share of the mean true daily energy of the case (the aims: 2 % on measured days, 5 % on
days with a logger gap that the energy counter spans), and for the gaps themselves the error
of the energy over the quarter-hours around them:

* **clipping days**: the clear days on which a system's inverter held its rating (the answer
  key's ``clipping`` windows), no other fault on the day;
* **polled plug**: the Shelly Plus Plug S read by a curl loop every 30 s, stamped by its
  ``aenergy.minute_ts`` (``pf-plusplug``), days without a fault;
* **inverted, with the setting**: the meters that count generation as negative and whose
  ``systems.toml`` entry says ``invert_power = true`` (``ka-ha``, ``pf-plusplug``);
* **counter-spanned gaps**: the days of the logger gaps of plugs with an energy counter
  (``dropped_samples`` in the key), gaps next to another fault (a clock jump) and those of the
  meter without ``invert_power`` left out;
* **inverted, no setting** (``ka-plusplug``): shown, not scored: its profile cannot be right
  until ``invert_power`` is set; what matters is that the build says why.

Prints the table, both versions' seconds and peak memory, and their ratio. Usage::

    python benchmarks/bench_truth.py [--seed 42] [--days 14] [--main /work/main] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
TZ = "Europe/Berlin"
#: aims of the issue: measured days, and days whose gap the counter spans [-]
AIM_MEASURED, AIM_GAP = 0.02, 0.05

_PIPELINE = """
import json, resource, sys, time, logging
logging.disable(logging.WARNING)
import mpvbench
from mpvbench.ingest import ingest
from mpvbench.profiles import build_profiles
from mpvbench.validate import validate_store
raw, store_dir, out = sys.argv[1:4]
store = mpvbench.open_store(store_dir)
t0 = time.perf_counter()
ingest(raw, store=store, progress=False)
t1 = time.perf_counter()
validate_store(store)
t2 = time.perf_counter()
build = build_profiles(store)
t3 = time.perf_counter()
store.profiles().to_parquet(out)
print(json.dumps({"ingest_s": t1 - t0, "validate_s": t2 - t1, "profiles_s": t3 - t2,
                  "notes": [str(n) for n in build.notes], "text": str(build),
                  "module": mpvbench.__file__,
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def _run(python: str, cwd: Path, *args: str) -> dict:
    out = subprocess.run(
        [python, "-c", _PIPELINE, *args], cwd=cwd, check=True, capture_output=True, text=True
    )
    lines = [x for x in out.stdout.splitlines() if x.startswith("{")]
    return json.loads(lines[-1])


def _daily(prof: pd.DataFrame) -> pd.DataFrame:
    """Energy per system and local day [Wh]; a missing interval holds no energy."""
    day = prof["ts"].dt.tz_convert(TZ).dt.strftime("%Y-%m-%d")
    e = prof["e_wh"].astype(float).fillna(0.0)
    return e.groupby([prof["system_id"], day]).sum().unstack(0)


def _fault_days(key: dict, sid: str, *, ignore: tuple[str, ...] = ()) -> set[str]:
    days = set()
    for f in key["faults"]:
        if f["system_id"] != sid or "start" not in f or f["kind"] in ignore:
            continue
        a = pd.Timestamp(f["start"]).tz_convert(TZ).normalize()
        b = pd.Timestamp(f["end"]).tz_convert(TZ)
        days.update(pd.date_range(a, b, freq="D").strftime("%Y-%m-%d"))
    return days


def cases(key: dict) -> dict[str, list[tuple[str, str]]]:
    """(system, local day) pairs of each scored case."""
    out: dict[str, list[tuple[str, str]]] = {
        "clipping days": [],
        "polled plug": [],
        "inverted, with the setting": [],
        "counter-spanned gaps": [],
    }
    for f in key["faults"]:
        if f["kind"] != "clipping":
            continue
        sid = f["system_id"]
        site = key["sites"][key["systems"][sid]["site"]]
        clipped = {pd.Timestamp(a).tz_convert(TZ).strftime("%Y-%m-%d") for a, _ in f["windows"]}
        other = _fault_days(key, sid, ignore=("clipping",))
        out["clipping days"] += [
            (sid, d) for d in sorted(clipped & set(site["clear_days"])) if d not in other
        ]
    days = sorted(key["systems"]["pf-plusplug"]["daily_e_wh"])
    bad = _fault_days(key, "pf-plusplug", ignore=("clipping",))
    out["polled plug"] = [("pf-plusplug", d) for d in days if d not in bad]
    for sid, s in key["systems"].items():
        if s["invert_power"] and s["meter_sign"] < 0:
            bad = _fault_days(key, sid, ignore=("clipping",))
            out["inverted, with the setting"] += [(sid, d) for d in days if d not in bad]
    for f in gaps(key):
        d = pd.Timestamp(f["start"]).tz_convert(TZ).strftime("%Y-%m-%d")
        out["counter-spanned gaps"].append((f["system_id"], d))
    return out


def gaps(key: dict) -> list[dict]:
    """The logger gaps that an energy counter spans, none next to another fault."""
    out = []
    for f in key["faults"]:
        if f["kind"] != "dropped_samples" or not f.get("counter"):
            continue
        s = key["systems"][f["system_id"]]
        if s["meter_sign"] < 0 and not s["invert_power"]:
            continue  # its power has the wrong sign until invert_power is set: not scored
        a, b = pd.Timestamp(f["start"]), pd.Timestamp(f["end"])
        near = [
            g for g in key["faults"]
            if g is not f and g["system_id"] == f["system_id"] and "start" in g
            and g["kind"] not in ("clipping", "dst_change", "inverted_sign")
            and pd.Timestamp(g["start"]) <= b + pd.Timedelta("2h")
            and pd.Timestamp(g["end"]) >= a - pd.Timedelta("2h")
        ]  # fmt: skip
        if not near:
            out.append(f)
    return out


def score(daily: pd.DataFrame, key: dict, pairs: list[tuple[str, str]]) -> tuple[float, float]:
    """(mean absolute error [Wh], as a share of the mean true energy [-])."""
    err, truth = [], []
    for sid, d in pairs:
        t = key["systems"][sid]["daily_e_wh"][d]
        v = daily[sid].get(d, 0.0) if sid in daily else 0.0
        err.append(abs(v - t))
        truth.append(t)
    if not pairs:
        return float("nan"), float("nan")
    return float(np.mean(err)), float(np.mean(err) / max(np.mean(truth), 1e-9))


def gap_score(prof: pd.DataFrame, key: dict) -> tuple[float, float, int]:
    """Error of the energy over the quarter-hours around each counter-spanned gap:
    (mean absolute error [Wh], as a share of the mean true energy, number of gaps)."""
    err, truth = [], []
    by = {sid: g.set_index("ts")["e_wh"] for sid, g in prof.groupby("system_id")}
    for f in gaps(key):
        q = f["true_quarter_hour_e_wh"]
        stamps = pd.DatetimeIndex(pd.to_datetime(list(q), utc=True))
        e = by.get(f["system_id"])
        v = float(e.reindex(stamps).fillna(0.0).sum()) if e is not None else 0.0
        t = float(sum(q.values()))
        err.append(abs(v - t))
        truth.append(t)
    if not err:
        return float("nan"), float("nan"), 0
    return float(np.mean(err)), float(np.mean(err) / max(np.mean(truth), 1e-9)), len(err)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--days", type=int, default=14)
    parser.add_argument("--main", type=Path, default=REPO.parent / "main")
    parser.add_argument("--keep", type=Path, help="keep the sample, stores and profiles here")
    args = parser.parse_args()
    main_python = args.main / ".venv" / "bin" / "python"
    if not main_python.is_file():
        sys.exit(f"Error: no interpreter at {main_python} (pass --main DIR of a checkout)")
    base = args.keep or Path(tempfile.mkdtemp(prefix="bench-truth-"))
    base.mkdir(parents=True, exist_ok=True)
    raw = base / "raw"
    try:
        if not (raw / "answer_key.json").is_file():
            from mpvbench.sample import generate_sample

            t0 = time.perf_counter()
            generate_sample(raw, seed=args.seed, days=args.days)
            print(f"sample: seed {args.seed}, {args.days} days ({time.perf_counter() - t0:.0f} s)")
        key = json.loads((raw / "answer_key.json").read_text())
        results, profiles = {}, {}
        for name, python, cwd in (
            ("this checkout", sys.executable, base),
            ("main", str(main_python), args.main),
        ):
            store = base / f"store-{name.replace(' ', '-')}"
            shutil.rmtree(store, ignore_errors=True)
            out = base / f"profiles-{name.replace(' ', '-')}.parquet"
            results[name] = _run(python, cwd, str(raw), str(store), str(out))
            profiles[name] = pd.read_parquet(out)
        names = list(results)
        print(f"\n{'':30s}" + "".join(f"{n:>26s}" for n in names))
        print(
            f"{'code':30s}"
            + "".join(f"{Path(results[n]['module']).parent.parent.name:>26s}" for n in names)
        )
        daily = {n: _daily(profiles[n]) for n in names}
        print(
            f"\n{'case (days)':30s}"
            + "".join(f"{'MAE daily energy':>26s}" for n in names)
            + "   aim"
        )
        for case, pairs in cases(key).items():
            aim = AIM_GAP if case.startswith("counter") else AIM_MEASURED
            cells = []
            for n in names:
                mae, share = score(daily[n], key, pairs)
                cells.append(f"{mae:9.1f} Wh ({share:6.2%})")
            print(
                f"{case + f' ({len(pairs)})':30s}"
                + "".join(f"{c:>26s}" for c in cells)
                + f"   <= {aim:.0%}"
            )
        cells = []
        for n in names:
            mae, share, k = gap_score(profiles[n], key)
            cells.append(f"{mae:9.1f} Wh ({share:6.2%})")
        print(f"{'  the gaps themselves' + f' ({k})':30s}" + "".join(f"{c:>26s}" for c in cells))
        truth = sum(key["systems"]["ka-plusplug"]["daily_e_wh"].values()) / 1000.0
        cells = []
        for n in names:
            got = float(profiles[n].loc[profiles[n].system_id == "ka-plusplug", "e_wh"].sum())
            says = "says why" if "inverted_sign" in results[n]["text"] else "silent"
            cells.append(f"{got / 1000:.1f} of {truth:.1f} kWh, {says}")
        print(f"{'inverted, no setting':30s}" + "".join(f"{c:>26s}" for c in cells))
        print(f"\n{'':30s}" + "".join(f"{'seconds':>13s}{'peak RSS MB':>13s}" for n in names))
        for stage in ("ingest_s", "validate_s", "profiles_s"):
            print(
                f"{stage[:-2]:30s}" + "".join(f"{results[n][stage]:13.1f}{'':13s}" for n in names)
            )
        total = {
            n: sum(results[n][s] for s in ("ingest_s", "validate_s", "profiles_s")) for n in names
        }
        print(
            f"{'all three':30s}"
            + "".join(f"{total[n]:13.1f}{results[n]['maxrss_kb'] / 1024:13,.0f}" for n in names)
        )
        a, b = names
        print(
            f"\nthis checkout / main: time {total[a] / total[b]:.2f}x, peak memory "
            f"{results[a]['maxrss_kb'] / results[b]['maxrss_kb']:.2f}x"
        )
    finally:
        if args.keep is None:
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()

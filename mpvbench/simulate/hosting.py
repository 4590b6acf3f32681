"""Hosting capacity: how many MPVs, or how large, before a grid limit is first exceeded.

:func:`hosting_capacity` answers a planner's question for one low-voltage grid: the largest MPV
concentration beta (or microinverter limit gamma1 [W], or module power gamma2 [Wp]) before the
first violation of each criterion, as a distribution over seeded Monte Carlo placements.

Criteria (:data:`CRITERIA`), evaluated at every step of the window
    ``en50160``  every in-service LV bus (``vn_kv`` < 1 kV) inside 0.90-1.10 pu (EN 50160);
    ``vde4105``  the voltage rise the MPVs cause stays within 3 % (VDE-AR-N 4105:2018, 5.3.2): the
                 difference of each LV bus voltage to the same placement's run without MPVs (same
                 seed, steps, loads, PV and batteries; :func:`~mpvbench.simulate.metrics.mpv_voltage_rise`);
    ``line``     every in-service line loaded at most 100 %;
    ``trafo``    every in-service transformer loaded at most 100 %.
    A value violates a criterion when any element at any step is beyond the limit (strictly).

The search
    The value runs over a ladder ``0 .. m`` (:attr:`HostingCapacityResult.values`):

    * ``beta``: beta only takes the values ``n / N`` (N load buses, one MPV per bus, as in
      :func:`~mpvbench.simulate.placement.choose_mpv_buses`), so the search runs over the integer
      number of MPVs n = 0 .. N. A placement is a random order of the N load buses (drawn from
      the placement's seed); the scenario with n MPVs has them at the first n buses of that order,
      so each placement adds MPVs one by one (common random numbers across n). The bus sets are
      uniform random subsets, as a study's beta draws them, but not the same draws as a study at
      ``beta = n / N`` with the same seed; n = N and n = 0 are exactly the study's beta = 1 and 0.
    * ``gamma1`` / ``gamma2``: the MPVs of a placement are those a study places at the scenario's
      ``beta`` with the placement's seed; the value runs over ``0, r, 2r, .., max`` (resolution r,
      default 10 W / 10 Wp; max: gamma2 for gamma1, above which the inverter limit no longer binds
      since an MPV feeds at most its module power; 10 000 Wp for gamma2). Each value is exactly
      the scenario a study runs with that gamma and seed.

    Value 0 is the run without MPVs (the VDE-AR-N 4105 witness). Bisection assumes that a
    criterion, once violated, stays violated as the value grows. That is checked on every
    placement: the neighbours of the found bracket are evaluated too, and every value evaluated
    for any criterion is compared with the bracket. Where one contradicts it, the placement's
    criterion is marked ``monotone = False`` with the values that contradict it, and its capacity
    is found by a scan from below instead (exact for beta; on the ladder for gamma) - the largest
    value before the first violation. A monotone bracket is not a proof: values between the
    evaluated ones are not seen.

    A criterion already violated without MPVs has no hosting capacity (status
    ``violated_without_mpvs``, with the element that violates it); ``existing="exclude"`` leaves the
    elements that violate a criterion without MPVs out of it instead (named in ``excluded``). A
    value whose power flow has no solution (a feeder beyond its transfer limit) counts as a
    violation of every criterion, named "no power-flow solution".

Cost
    Per placement the scenario is built once (at the largest value); a value only remakes the MPV
    powers, re-runs the BES dispatch when the strategy depends on generation (PV-BES-1/2/3) and
    solves the batched power flow of the window (:func:`~mpvbench.simulate.engine.solve_timeseries`);
    values are evaluated once and shared by the criteria. The grid template is built once per
    process (:mod:`mpvbench.simulate.scenario` caches it).

Defaults (:func:`default_scenario`): a planner's worst case - the case studies' clear summer day
(:data:`mpvbench.simulate.cases.CASE_DAY`, 96 steps), batteries idle (``strategy="none"``: no
storage flattens the MPVs' feed-in), Q(V) on the PV and BES inverters, gamma1 = 800 W and
gamma2 = 2000 Wp (the German limits since 2024), beta = 100 % for the gamma searches, 20 placements.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from mpvbench.errors import ConfigError, PowerFlowNotConverged
from mpvbench.simulate.cases import CASE_DAY
from mpvbench.simulate.config import QControlConfig, ScenarioConfig, StudyConfig
from mpvbench.simulate.metrics import (
    EN50160_VM_MAX_PU,
    EN50160_VM_MIN_PU,
    LV_MAX_KV,
    OVERLOAD_PERCENT,
    VDE4105_RISE_LIMIT_PU,
    mpv_voltage_rise,
)

log = logging.getLogger(__name__)

__all__ = [
    "CRITERIA",
    "CRITERION_LABELS",
    "PARAMS",
    "DEFAULT_PLACEMENTS",
    "default_scenario",
    "hosting_capacity",
    "first_violation",
    "HostingCapacityResult",
    "PlacementCapacity",
    "CriterionCapacity",
    "Worst",
]

Param = Literal["beta", "gamma1", "gamma2"]
Existing = Literal["strict", "exclude"]

#: the criteria, in the order they are reported
CRITERIA = ("en50160", "vde4105", "line", "trafo")
CRITERION_LABELS = {
    "en50160": "EN 50160 band 0.90-1.10 pu",
    "vde4105": "VDE-AR-N 4105 rise <= 3 %",
    "line": "line loading <= 100 %",
    "trafo": "transformer loading <= 100 %",
}
#: the parameters a search can vary, and the ScenarioConfig field of each
PARAMS = ("beta", "gamma1", "gamma2")
PARAM_FIELDS = {"beta": "beta", "gamma1": "gamma1_w", "gamma2": "gamma2_wp"}
PARAM_UNITS = {"beta": "", "gamma1": "W", "gamma2": "Wp"}
DEFAULT_PLACEMENTS = 20
#: ladder step of the gamma searches [W], [Wp]
DEFAULT_RESOLUTION = {"gamma1": 10.0, "gamma2": 10.0}
#: upper end of the gamma2 search [Wp] (five times the 2000 Wp German limit)
DEFAULT_GAMMA2_MAX_WP = 10_000.0
#: the defaults of :func:`default_scenario`
DEFAULT_START = CASE_DAY
DEFAULT_STEPS = 96
DEFAULT_STRATEGY = "none"
DEFAULT_GAMMA1_W = 800.0
DEFAULT_GAMMA2_WP = 2000.0
#: spawn key of a placement's own stream (the order in which a beta search adds MPVs); far from
#: the scenario's component streams 0, 1, ... and the engine's 1000
PLACEMENT_SPAWN_KEY = 1001
#: percentiles of the summary [%]
PERCENTILES = (5.0, 50.0, 95.0)
#: strategies whose BES dispatch depends on the generation (so on the MPVs)
_GENERATION_STRATEGIES = ("PV-BES-1", "PV-BES-2", "PV-BES-3")

Status = Literal["limited", "not_limited", "violated_without_mpvs", "not_evaluated"]


def default_scenario(grid: str) -> ScenarioConfig:
    """The scenario a search starts from when none is given (module docstring, "Defaults")."""
    return ScenarioConfig(
        scenario_id="hosting-capacity",
        grid=grid,
        start=DEFAULT_START,
        n_steps=DEFAULT_STEPS,
        beta=1.0,
        gamma1_w=DEFAULT_GAMMA1_W,
        gamma2_wp=DEFAULT_GAMMA2_WP,
        strategy=DEFAULT_STRATEGY,
        qcontrol=QControlConfig(mode="qv"),
    )


# --- results --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Worst:
    """The worst point of one criterion in one run: the element closest to (or furthest beyond) its
    limit.

    Attributes
    ----------
    violated : bool
        Some element is beyond the limit at some step.
    value : float
        Its value: bus voltage [pu] (en50160), voltage rise [pu] (vde4105), loading [%] (line,
        trafo); NaN for a run without power-flow solution.
    limit : float
        The limit it is held against (0.90 or 1.10 pu, 0.03 pu, 100 %).
    element_type : str
        ``"bus"``, ``"line"``, ``"trafo"``, or ``"power flow"`` (no solution).
    element : int or None
        Index in ``net.bus`` / ``net.line`` / ``net.trafo``.
    name : str
        The element's name (its index where it has none).
    step : int or None
        Step of the window (0-based) and ``time`` its UTC interval-start stamp (ISO 8601).
    count : int
        Element-steps beyond the limit.
    """

    violated: bool
    value: float
    limit: float
    element_type: str
    element: int | None
    name: str
    step: int | None
    time: str | None
    count: int

    def to_dict(self) -> dict[str, Any]:
        """Plain data (NaN as None)."""
        return {k: _plain(v) for k, v in dataclasses.asdict(self).items()}


@dataclass
class CriterionCapacity:
    """The hosting capacity of one placement for one criterion (or ``"all"`` of them).

    Attributes
    ----------
    criterion : str
        One of :data:`CRITERIA`, or ``"all"``.
    status : str
        ``"limited"`` (a violation within the searched range), ``"not_limited"`` (none up to the
        largest value: ``capacity`` is a lower bound), ``"violated_without_mpvs"`` (no capacity),
        ``"not_evaluated"`` (no element to check, e.g. every one excluded).
    capacity : float or None
        Largest value before the first violation [the parameter's unit; beta as a share 0-1].
    index : int or None
        Its position on the ladder (for beta: the number of MPVs).
    first_violation : Worst or None
        The run at the next value up (``first_violation_value``): where and when it is violated.
    at_capacity : Worst or None
        The criterion's worst point at the capacity (its margin).
    monotone : bool
        False where an evaluated value contradicts the bisection bracket (``against``: the
        ladder indices that do); the capacity then comes from a scan from below.
    binding : tuple of str
        For ``"all"``: the criteria violated first.
    excluded : tuple of str
        Elements left out of the criterion (``existing="exclude"``).
    """

    criterion: str
    status: Status
    capacity: float | None = None
    index: int | None = None
    first_violation_value: float | None = None
    first_violation: Worst | None = None
    at_capacity: Worst | None = None
    monotone: bool = True
    against: tuple[int, ...] = ()
    binding: tuple[str, ...] = ()
    excluded: tuple[str, ...] = ()
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain data (NaN as None)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Worst):
                value = value.to_dict()
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = _plain(value)
        return out


@dataclass
class PlacementCapacity:
    """One Monte Carlo placement: its seed, MPVs and the capacity per criterion.

    ``mpv_buses`` are the buses of its MPVs: for beta in the order they are added (the first n
    make the n-MPV scenario), for gamma the buses of the scenario's MPVs.
    """

    placement: int
    seed: int
    mpv_buses: tuple[int, ...]
    criteria: dict[str, CriterionCapacity]
    overall: CriterionCapacity
    evaluations: int
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return {
            "placement": self.placement,
            "seed": self.seed,
            "mpv_buses": list(self.mpv_buses),
            "criteria": {c: r.to_dict() for c, r in self.criteria.items()},
            "all": self.overall.to_dict(),
            "evaluations": self.evaluations,
            "seconds": self.seconds,
        }


@dataclass
class HostingCapacityResult:
    """Result of :func:`hosting_capacity`.

    Attributes
    ----------
    grid : str
        The grid.
    param : {"beta", "gamma1", "gamma2"}
        The parameter searched.
    criteria : tuple of str
        The criteria evaluated.
    scenario : ScenarioConfig
        The scenario every placement starts from (its ``seed`` is replaced per placement).
    seed : int
        Seed of the placement seeds (``StudyConfig(seed=seed, repeats=placements)``'s scenario seeds).
    existing : {"strict", "exclude"}
        How violations without MPVs are treated.
    values : ndarray
        The ladder of values searched [beta as a share; W; Wp].
    n_load_buses : int
        Load buses of the grid (beta = n / n_load_buses).
    n_mpv : int
        MPVs of a placement at the largest value.
    placements : list of PlacementCapacity
    seconds : float
        Wall time of the search [s].
    """

    grid: str
    param: Param
    criteria: tuple[str, ...]
    scenario: ScenarioConfig
    seed: int
    existing: Existing
    values: np.ndarray
    n_load_buses: int
    n_mpv: int
    placements: list[PlacementCapacity]
    seconds: float
    resolution: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def unit(self) -> str:
        """Unit of the capacities ("" for beta, a share 0-1)."""
        return PARAM_UNITS[self.param]

    @property
    def evaluations(self) -> int:
        """Power-flow runs of the whole search (one per placement and value evaluated)."""
        return sum(p.evaluations for p in self.placements)

    def capacities(self, criterion: str = "all") -> list[CriterionCapacity]:
        """The capacity of every placement for one criterion (or ``"all"``)."""
        return [p.overall if criterion == "all" else p.criteria[criterion] for p in self.placements]

    def summary(self) -> pd.DataFrame:
        """One row per criterion and one for ``"all"``: percentiles over the placements.

        Columns: ``criterion``, ``label``, ``p5``, ``median``, ``p95`` (over the placements with a
        capacity, the empirical quantiles: attained values, numpy's ``inverted_cdf``; with 20
        placements the 5th percentile is the smallest capacity; beta as a share), ``p5_lower_bound``,
        ``median_lower_bound``, ``p95_lower_bound`` (True where the percentile rests on a placement
        not limited within the range, so that it is only a lower bound), ``n_placements``,
        ``n_limited``, ``n_not_limited``, ``n_violated_without_mpvs``, ``n_not_evaluated``,
        ``n_not_monotone``, ``at_capacity_median`` (the median over the placements of the
        criterion's worst value at the capacity: its margin; [pu] or [%]), ``n_binding`` (placements where the criterion is violated first, or
        violated without MPVs), ``binding_element`` (the element most often violated first there,
        with its count) and, for beta, ``median_n_mpv``.
        """
        return pd.DataFrame([self._summary_row(c) for c in (*self.criteria, "all")])

    def _summary_row(self, crit: str) -> dict[str, Any]:
        caps = self.capacities(crit)
        have = [c for c in caps if c.status in ("limited", "not_limited")]
        order = np.argsort(np.array([c.capacity for c in have], dtype=float), kind="stable")
        values = np.array([have[k].capacity for k in order], dtype=float)
        censored = np.array([have[k].status == "not_limited" for k in order], dtype=bool)
        row: dict[str, Any] = {
            "criterion": crit,
            "label": CRITERION_LABELS.get(crit, "all criteria"),
        }
        for q, key in zip(PERCENTILES, ("p5", "median", "p95"), strict=True):
            if len(values):
                # the empirical quantile (numpy's "inverted_cdf"): an attained capacity, the
                # smallest that at least q % of the placements do not exceed
                k = max(int(math.ceil(len(values) * q / 100.0 - 1e-9)) - 1, 0)
                row[key] = float(values[k])
                row[f"{key}_lower_bound"] = bool(censored[k])
            else:
                row[key] = float("nan")
                row[f"{key}_lower_bound"] = False
        margins = [c.at_capacity.value for c in have if c.at_capacity is not None]
        row["at_capacity_median"] = float(np.median(margins)) if margins else float("nan")
        row["n_placements"] = len(caps)
        for status in ("limited", "not_limited", "violated_without_mpvs", "not_evaluated"):
            row[f"n_{status}"] = sum(c.status == status for c in caps)
        row["n_not_monotone"] = sum(not c.monotone for c in caps)
        if crit == "all":
            first = [p.overall.first_violation for p in self.placements]
        else:
            first = [
                p.criteria[crit].first_violation
                for p in self.placements
                if crit in p.overall.binding
            ]
        first = [w for w in first if w is not None]
        row["n_binding"] = len(first)
        row["binding_element"] = ""
        if first:
            counts = pd.Series([f"{w.element_type} {w.name}" for w in first]).value_counts()
            row["binding_element"] = f"{counts.index[0]} ({int(counts.iloc[0])} of {len(caps)})"
        if self.param == "beta":
            row["median_n_mpv"] = row["median"] * self.n_load_buses
        return row

    def table(self) -> pd.DataFrame:
        """One row per placement and criterion (and ``"all"``): capacity, status, first violation."""
        rows = []
        for p in self.placements:
            for crit, cap in [*p.criteria.items(), ("all", p.overall)]:
                fv = cap.first_violation
                rows.append(
                    {
                        "placement": p.placement,
                        "seed": p.seed,
                        "criterion": crit,
                        "status": cap.status,
                        "capacity": cap.capacity,
                        "index": cap.index,
                        "first_violation_value": cap.first_violation_value,
                        "element_type": fv.element_type if fv else None,
                        "element": fv.element if fv else None,
                        "name": fv.name if fv else None,
                        "step": fv.step if fv else None,
                        "time": fv.time if fv else None,
                        "value": fv.value if fv else None,
                        "limit": fv.limit if fv else None,
                        "monotone": cap.monotone,
                        "binding": ",".join(cap.binding) if crit == "all" else None,
                    }
                )
        return pd.DataFrame(rows)

    def compliant_share(self) -> pd.DataFrame:
        """Share of placements still compliant at every value of the ladder [0-1].

        Index: the ladder values; one column per criterion and ``"all"``. A placement is compliant
        at a value up to its capacity; one violated without MPVs never is; placements not
        evaluated for a criterion are left out of its share.
        """
        out = {}
        idx = np.arange(len(self.values))
        for crit in (*self.criteria, "all"):
            caps = [c for c in self.capacities(crit) if c.status != "not_evaluated"]
            if not caps:
                out[crit] = np.full(len(idx), np.nan)
                continue
            top = np.array([c.index if c.index is not None else -1 for c in caps])
            out[crit] = (top[None, :] >= idx[:, None]).mean(axis=1)
        return pd.DataFrame(out, index=pd.Index(self.values, name=self.param))

    def to_dict(self) -> dict[str, Any]:
        """The whole result as plain data (``--json``)."""
        summary = self.summary()
        return {
            "grid": self.grid,
            "param": self.param,
            "field": PARAM_FIELDS[self.param],
            "unit": self.unit,
            "criteria": list(self.criteria),
            "existing": self.existing,
            "seed": self.seed,
            "placements": len(self.placements),
            "n_load_buses": self.n_load_buses,
            "n_mpv": self.n_mpv,
            "values": {
                "first": float(self.values[0]),
                "last": float(self.values[-1]),
                "count": len(self.values),
                "step": (1.0 / self.n_load_buses) if self.param == "beta" else self.resolution,
                "rule": _ladder_rule(self),
            },
            "scenario": self.scenario.to_dict(),
            "summary": [{k: _plain(v) for k, v in r.items()} for r in summary.to_dict("records")],
            "results": [p.to_dict() for p in self.placements],
            "evaluations": self.evaluations,
            "seconds": self.seconds,
            "notes": list(self.notes),
        }

    def to_json(self) -> str:
        """:meth:`to_dict` as one JSON object."""
        return json.dumps(self.to_dict(), indent=1, allow_nan=False)

    def figure_png(self) -> bytes:
        """The share of placements still compliant against the value, one line per criterion."""
        return _figure(self)

    def write(self, out: str | os.PathLike[str]) -> dict[str, Path]:
        """Write ``hosting-capacity.json``, ``hosting-capacity.png`` and
        ``hosting-capacity-placements.csv`` into the folder ``out`` (each file atomically)."""
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        paths = {
            "json": folder / "hosting-capacity.json",
            "figure": folder / "hosting-capacity.png",
            "placements": folder / "hosting-capacity-placements.csv",
        }
        write_atomic(paths["json"], (self.to_json() + "\n").encode("utf-8"))
        write_atomic(paths["figure"], self.figure_png())
        write_atomic(paths["placements"], self.table().to_csv(index=False).encode("utf-8"))
        return paths


def _ladder_rule(result: HostingCapacityResult) -> str:
    if result.param == "beta":
        return (
            f"beta = n / {result.n_load_buses} for n = 0 .. {result.n_load_buses} MPVs (one per "
            "load bus); beta takes no other values"
        )
    unit = result.unit
    return (
        f"{result.param} = 0, {result.resolution:g}, {2 * result.resolution:g}, .. "
        f"{result.values[-1]:g} {unit}"
    )


def write_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace ``path`` with ``data``: a temporary file beside it, then one rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _plain(value: Any) -> Any:
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


# --- the search -------------------------------------------------------------------------------------


def first_violation(
    violated: Callable[[int], bool],
    n: int,
    *,
    known: Callable[[], Mapping[int, bool]] | None = None,
) -> tuple[int | None, bool, tuple[int, ...]]:
    """The first index of ``1 .. n`` at which ``violated`` holds, by bisection, with a check.

    Parameters
    ----------
    violated : callable
        ``violated(i)`` for a ladder index ``i``; ``violated(0)`` must be False (the caller
        checks it). Called once per index at most.
    n : int
        The largest index.
    known : callable, optional
        Further evaluated indices and their outcome (e.g. evaluated for another criterion); they
        take part in the check.

    Returns
    -------
    tuple
        The first violated index (None: none up to ``n``), whether every evaluated index agrees
        with a single switch from compliant to violated there, and the indices that do not.
        Bisection assumes that switch; the neighbours of the bracket are evaluated as a check,
        and where any evaluated index contradicts it, the first violation is found by a scan
        ``1, 2, ..`` instead (so the result is the exact first violation on the ladder).
    """
    seen: dict[int, bool] = {0: False}

    def check(i: int) -> bool:
        if i not in seen:
            seen[i] = bool(violated(i))
        return seen[i]

    if n < 1:
        return None, True, ()
    # start from what is known already: the smallest violated index and the largest compliant
    # one below it (only the evaluations of this search and the caller's decide the result)
    outcome = {**(dict(known()) if known else {}), **seen}
    violated_at = [j for j, v in outcome.items() if v and 0 < j <= n]
    hi: int | None = min(violated_at) if violated_at else (n if check(n) else None)
    if hi is not None:
        lo = max(j for j, v in {**outcome, **seen}.items() if not v and j < hi)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if check(mid):
                hi = mid
            else:
                lo = mid
        first: int | None = hi
    else:
        lo, first = n, None
    if lo >= 1:
        check(lo - 1)
    if first is not None and first < n:
        check(first + 1)

    def contradicting(cut: int | None) -> set[int]:
        outcome = {**(dict(known()) if known else {}), **seen}
        edge = n + 1 if cut is None else cut
        return {j for j, v in outcome.items() if (j < edge and v) or (j >= edge and not v)}

    against = contradicting(first)
    if not against:
        return first, True, ()
    first = next((j for j in range(1, n + 1) if check(j)), None)
    return first, False, tuple(sorted(against | contradicting(first)))


def _names(df: pd.DataFrame) -> np.ndarray:
    names = df["name"] if "name" in df else pd.Series(None, index=df.index, dtype=object)
    return np.array(
        [str(v) if isinstance(v, str) and v.strip() else str(i) for i, v in names.items()],
        dtype=object,
    )


class _Placement:
    """One placement: the scenario built once, its runs evaluated on demand and remembered."""

    def __init__(
        self,
        config: ScenarioConfig,
        *,
        param: Param,
        criteria: tuple[str, ...],
        existing: Existing,
        store: Any,
    ):
        from mpvbench.simulate.bes import draw_bes_params
        from mpvbench.simulate.scenario import build_scenario, scenario_rngs

        self.config = config
        self.param = param
        self.values = np.zeros(1)  # the ladder, set by the caller; index 0 is "without MPVs"
        self.criteria = criteria
        build = dataclasses.replace(config, beta=1.0) if param == "beta" else config
        sc = build_scenario(build, store=store)
        self.scenario = sc
        net = sc.net
        self.mpv_cols = net.sgen.index.get_indexer(sc.mpv["sgen"])
        sgen = sc.injections.sgen_p_mw
        self.mpv_full = sgen[:, self.mpv_cols].copy()
        self.sgen_fixed = sgen.copy()
        self.sgen_fixed[:, self.mpv_cols] = 0.0
        self.per_wp = sc.info.get("mpv_per_wp")
        self.noise = sc.info.get("mpv_noise_factor")
        mpv_buses = sc.mpv["bus"].to_numpy(dtype=np.int64)
        if param == "beta":
            rng = np.random.default_rng(
                np.random.SeedSequence(config.seed, spawn_key=(PLACEMENT_SPAWN_KEY,))
            )
            self.order = rng.permutation(len(self.mpv_cols))
            self.mpv_buses = tuple(int(b) for b in mpv_buses[self.order])
        else:
            self.order = np.arange(len(self.mpv_cols))
            self.mpv_buses = tuple(int(b) for b in mpv_buses)
        self.redispatch = config.strategy in _GENERATION_STRATEGIES and len(net.storage) > 0
        if self.redispatch:
            self.bes_params = draw_bes_params(
                net.storage, config.bes, scenario_rngs(config.seed)["bes"]
            )
        self.storage_in_service = net.storage.in_service.to_numpy(bool)
        # elements the criteria look at
        self.lv = np.flatnonzero(
            (net.bus.vn_kv.to_numpy(dtype=float) < LV_MAX_KV) & net.bus.in_service.to_numpy(bool)
        )
        self.lines = np.flatnonzero(net.line.in_service.to_numpy(bool))
        self.trafos = np.flatnonzero(net.trafo.in_service.to_numpy(bool))
        self.names = {
            "bus": _names(net.bus),
            "line": _names(net.line),
            "trafo": _names(net.trafo),
        }
        self.index = {"bus": net.bus.index, "line": net.line.index, "trafo": net.trafo.index}
        self.stamps = [ts.isoformat() for ts in sc.timestamps]
        self.excluded: dict[str, tuple[str, ...]] = dict.fromkeys(criteria, ())
        loads = net.load[net.load.in_service.astype(bool)]
        self.n_load_buses = int(loads.bus.nunique())
        self.memo: dict[int, dict[str, Worst | None]] = {}
        self.vm0: np.ndarray | None = None
        base = self._solve(0)
        if isinstance(base, PowerFlowNotConverged):
            raise base
        self.vm0 = base.vm_pu
        if existing == "exclude":
            self._exclude(base)
        self.memo[0] = self._criteria(base)

    # -- the runs

    def mpv_p_mw(self, i: int) -> np.ndarray:
        """MPV powers (T, n_mpv) [MW] at ladder index ``i``."""
        from mpvbench.simulate.mpv_profiles import mpv_power_w, w_to_mw

        if self.param == "beta":
            p = np.zeros_like(self.mpv_full)
            on = self.order[:i]
            p[:, on] = self.mpv_full[:, on]
            return p
        value = float(self.values[i])
        if value <= 0 or self.per_wp is None:
            return np.zeros_like(self.mpv_full)
        g1 = value if self.param == "gamma1" else self.config.gamma1_w
        g2 = value if self.param == "gamma2" else self.config.gamma2_wp
        # as build_scenario makes them: clip(per_wp * gamma2, 0, gamma1), noise, clip at gamma1
        p = w_to_mw(mpv_power_w(self.per_wp, gamma1_w=g1, gamma2_wp=g2))
        return np.minimum(p * self.noise, w_to_mw(g1))

    def injections(self, i: int):
        """The injections of the run at ladder index ``i``."""
        from mpvbench.simulate.engine import Injections
        from mpvbench.simulate.strategies import dispatch

        sc = self.scenario
        sgen = self.sgen_fixed.copy()
        sgen[:, self.mpv_cols] = self.mpv_p_mw(i)
        storage = sc.injections.storage_p_mw
        if self.redispatch:
            bes = dispatch(
                self.config.strategy,
                net=sc.net,
                zones=sc.zones,
                load_p_mw=sc.injections.load_p_mw,
                sgen_p_mw=sgen,
                timestamps=sc.timestamps,
                params=self.bes_params,
                bes=self.config.bes,
                dt_h=self.config.step_minutes / 60.0,
            )
            storage = bes.storage_p_mw
            storage[:, ~self.storage_in_service] = 0.0
        return Injections(
            load_p_mw=sc.injections.load_p_mw,
            load_q_mvar=sc.injections.load_q_mvar,
            sgen_p_mw=np.ascontiguousarray(sgen),
            storage_p_mw=np.ascontiguousarray(storage),
        )

    def _solve(self, i: int):
        from mpvbench.simulate.engine import solve_timeseries
        from mpvbench.simulate.study import ENGINE_SPAWN_KEY

        cfg = self.config
        # the engine's stream as run_scenario seeds it (voltage measurement error)
        rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(ENGINE_SPAWN_KEY,)))
        try:
            return solve_timeseries(
                self.scenario.net,
                self.injections(i),
                qcontrol=cfg.qcontrol,
                controlled=self.scenario.controlled,
                engine=cfg.engine,
                rng=rng,
                scenario_id=f"{cfg.scenario_id} at {self.param} = {self.values[i]:g}"
                if i
                else f"{cfg.scenario_id} without MPVs",
            )
        except PowerFlowNotConverged as exc:
            return exc

    def evaluate(self, i: int) -> dict[str, Worst | None]:
        """Every criterion's worst point at ladder index ``i`` (None: nothing to evaluate)."""
        hit = self.memo.get(i)
        if hit is None:
            result = self._solve(i)
            if isinstance(result, PowerFlowNotConverged):
                step = result.step
                hit = {
                    c: Worst(
                        violated=True,
                        value=float("nan"),
                        limit=float("nan"),
                        element_type="power flow",
                        element=None,
                        name="no power-flow solution",
                        step=step,
                        time=self.stamps[step] if step is not None else None,
                        count=0,
                    )
                    for c in self.criteria
                }
            else:
                hit = self._criteria(result)
            self.memo[i] = hit
        return hit

    # -- the criteria

    def _exclude(self, base) -> None:
        """Leave out of each criterion the elements that violate it without MPVs."""
        vm = base.vm_pu[:, self.lv]
        with np.errstate(invalid="ignore"):
            bad = np.any((vm < EN50160_VM_MIN_PU) | (vm > EN50160_VM_MAX_PU), axis=0)
        self.excluded["en50160"] = tuple(self.names["bus"][self.lv[bad]])
        self.lv_en = self.lv[~bad]
        for table, cols, loading in (
            ("line", self.lines, base.line_loading_percent),
            ("trafo", self.trafos, base.trafo_loading_percent),
        ):
            over = np.any(loading[:, cols] > OVERLOAD_PERCENT, axis=0)
            self.excluded[table] = tuple(self.names[table][cols[over]])
            setattr(self, f"{table}s_kept", cols[~over])
        for c in list(self.excluded):
            if c not in self.criteria:
                self.excluded.pop(c)

    def _cols(self, criterion: str) -> np.ndarray:
        if criterion == "en50160":
            return getattr(self, "lv_en", self.lv)
        if criterion == "vde4105":
            return self.lv
        return getattr(
            self, f"{criterion}s_kept", self.lines if criterion == "line" else self.trafos
        )

    def _worst(self, table, cols, values, flat_j, violated, limit, count) -> Worst:
        step, k = np.unravel_index(flat_j, values.shape)
        pos = int(cols[k])
        return Worst(
            violated=bool(violated),
            value=float(values[step, k]),
            limit=float(limit),
            element_type=table,
            element=int(self.index[table][pos]),
            name=str(self.names[table][pos]),
            step=int(step),
            time=self.stamps[int(step)],
            count=int(count),
        )

    def _criteria(self, result) -> dict[str, Worst | None]:
        out: dict[str, Worst | None] = {}
        for crit in self.criteria:
            cols = self._cols(crit)
            if crit == "en50160":
                vm = result.vm_pu[:, cols]
                if vm.size == 0 or np.all(np.isnan(vm)):
                    out[crit] = None
                    continue
                under, over = EN50160_VM_MIN_PU - vm, vm - EN50160_VM_MAX_PU
                beyond = np.fmax(under, over)
                j = int(np.nanargmax(beyond))
                limit = EN50160_VM_MIN_PU if under.flat[j] >= over.flat[j] else EN50160_VM_MAX_PU
                with np.errstate(invalid="ignore"):
                    count = int(np.sum(beyond > 0))
                out[crit] = self._worst("bus", cols, vm, j, beyond.flat[j] > 0, limit, count)
            elif crit == "vde4105":
                vm = result.vm_pu[:, cols]
                if vm.size == 0 or np.all(np.isnan(vm)):
                    out[crit] = None
                    continue
                rise = mpv_voltage_rise(vm, self.vm0[:, cols])
                j = int(
                    np.ravel_multi_index((rise["mpv_rise_step"], rise["mpv_rise_bus"]), vm.shape)
                )
                diff = vm - self.vm0[:, cols]
                out[crit] = self._worst(
                    "bus",
                    cols,
                    diff,
                    j,
                    rise["mpv_rise_count"] > 0,
                    VDE4105_RISE_LIMIT_PU,
                    rise["mpv_rise_count"],
                )
            else:
                loading = (
                    result.line_loading_percent if crit == "line" else result.trafo_loading_percent
                )[:, cols]
                if loading.size == 0 or np.all(np.isnan(loading)):
                    out[crit] = None
                    continue
                j = int(np.nanargmax(loading))
                count = int(np.sum(loading > OVERLOAD_PERCENT))
                out[crit] = self._worst(
                    crit,
                    cols,
                    loading,
                    j,
                    loading.flat[j] > OVERLOAD_PERCENT,
                    OVERLOAD_PERCENT,
                    count,
                )
        return out

    # -- the capacity per criterion

    def capacity(self, crit: str) -> CriterionCapacity:
        """Search the ladder for this criterion's first violation."""
        base = self.memo[0][crit]
        excluded = self.excluded.get(crit, ())
        if base is None:
            why = "every element violates it without MPVs (excluded)" if excluded else "no element"
            return CriterionCapacity(crit, "not_evaluated", excluded=excluded, note=why)
        if base.violated:
            return CriterionCapacity(
                crit,
                "violated_without_mpvs",
                first_violation=base,
                first_violation_value=0.0,
                excluded=excluded,
                note=f"violated without MPVs at {base.element_type} {base.name}",
            )
        m = len(self.values) - 1
        first, monotone, against = first_violation(
            lambda i: self.evaluate(i)[crit].violated,
            m,
            known=lambda: {
                j: r[crit].violated for j, r in self.memo.items() if r[crit] is not None
            },
        )
        if first is None:
            index, status = m, "not_limited"
        else:
            index, status = first - 1, "limited"
        note = ""
        if not monotone:
            shown = ", ".join(f"{self.values[j]:g}" for j in against)
            note = (
                f"not monotone in {self.param}: the outcome at {shown} contradicts a single switch "
                "from compliant to violated; the capacity comes from a scan from below"
            )
        return CriterionCapacity(
            crit,
            status,
            capacity=float(self.values[index]),
            index=int(index),
            first_violation_value=None if first is None else float(self.values[first]),
            first_violation=None if first is None else self.memo[first][crit],
            at_capacity=self.memo[index][crit]
            if index in self.memo
            else self.evaluate(index)[crit],
            monotone=monotone,
            against=against,
            excluded=excluded,
            note=note,
        )


def _overall(caps: dict[str, CriterionCapacity], values: np.ndarray) -> CriterionCapacity:
    """The capacity under all criteria together: the smallest, and the criteria that bind."""
    monotone = all(c.monotone for c in caps.values())
    pre = [c for c in caps.values() if c.status == "violated_without_mpvs"]
    if pre:
        return CriterionCapacity(
            "all",
            "violated_without_mpvs",
            first_violation=pre[0].first_violation,
            first_violation_value=0.0,
            binding=tuple(c.criterion for c in pre),
            monotone=monotone,
            note="; ".join(c.note for c in pre),
        )
    defined = [c for c in caps.values() if c.status in ("limited", "not_limited")]
    if not defined:
        return CriterionCapacity("all", "not_evaluated", note="no criterion could be evaluated")
    m = len(values) - 1
    first = {c.criterion: (c.index + 1 if c.status == "limited" else m + 1) for c in defined}
    lowest = min(first.values())
    if lowest > m:
        return CriterionCapacity(
            "all", "not_limited", capacity=float(values[m]), index=m, monotone=monotone
        )
    binding = tuple(c for c in first if first[c] == lowest)
    lead = caps[binding[0]]
    return CriterionCapacity(
        "all",
        "limited",
        capacity=float(values[lowest - 1]),
        index=lowest - 1,
        first_violation_value=float(values[lowest]),
        first_violation=lead.first_violation,
        monotone=monotone,
        binding=binding,
    )


def _ladder(param: Param, base: ScenarioConfig, n_load_buses: int, max_value, resolution):
    if param == "beta":
        if max_value is not None or resolution is not None:
            raise ConfigError(
                "beta is searched over every number of MPVs 0 .. N (one per load bus); "
                "--max and --resolution are for gamma1 and gamma2"
            )
        return np.arange(n_load_buses + 1) / n_load_buses, None
    res = DEFAULT_RESOLUTION[param] if resolution is None else float(resolution)
    if not (math.isfinite(res) and res > 0):
        raise ConfigError(f"resolution: must be a positive number, got {resolution!r}")
    if max_value is None:
        top = base.gamma2_wp if param == "gamma1" else DEFAULT_GAMMA2_MAX_WP
    else:
        top = float(max_value)
    if not (math.isfinite(top) and top > 0):
        raise ConfigError(f"max: must be a positive number, got {max_value!r}")
    n = int(math.ceil(top / res - 1e-9))
    if n > 100_000:
        raise ConfigError(
            f"{param}: {n:,} values from 0 to {top:g} in steps of {res:g}; use a coarser resolution"
        )
    return np.minimum(np.arange(n + 1) * res, top), res


def _check_base(base: ScenarioConfig, param: Param) -> None:
    if base.conventions != "mpvbench":
        raise ConfigError(
            "hosting capacity runs under the mpvbench conventions; the study sets "
            f"conventions = {base.conventions!r}"
        )
    if base.alpha_target is not None:
        raise ConfigError(
            "alpha_target scales gamma2 to a penetration; a hosting-capacity search sets gamma2 "
            "itself: remove alpha_target"
        )
    if param != "beta" and base.beta <= 0:
        raise ConfigError(f"a {param} search needs MPVs: beta must be > 0, got {base.beta:g}")


def hosting_capacity(
    grid: str | None = None,
    *,
    param: Param = "beta",
    criteria: Sequence[str] = CRITERIA,
    placements: int = DEFAULT_PLACEMENTS,
    seed: int = 0,
    scenario: ScenarioConfig | None = None,
    existing: Existing = "strict",
    max_value: float | None = None,
    resolution: float | None = None,
    store: Any = None,
    progress: Callable[[str], None] | None = None,
) -> HostingCapacityResult:
    """The hosting capacity of a grid for MPVs, per criterion, over seeded placements.

    Parameters
    ----------
    grid : str, optional
        SimBench code or pandapower JSON file; replaces ``scenario.grid``. One of ``grid`` and
        ``scenario`` is needed.
    param : {"beta", "gamma1", "gamma2"}
        What to search: the MPV concentration beta [0-1] (over the number of MPVs), the
        microinverter limit gamma1 [W] or the module power gamma2 [Wp].
    criteria : sequence of str
        Any of :data:`CRITERIA` (default all four).
    placements : int
        Monte Carlo placements (>= 1); placement ``r`` has the seed of repetition ``r`` of
        ``StudyConfig(seed=seed, repeats=placements)``.
    seed : int
        Seed of the placement seeds (>= 0).
    scenario : ScenarioConfig, optional
        The scenario to start from (window, strategy, Q control, batteries, gamma1/gamma2, and
        beta for the gamma searches); default :func:`default_scenario`. Its seed is replaced per
        placement; ``conventions="pide"`` and ``alpha_target`` are refused.
    existing : {"strict", "exclude"}
        ``"strict"``: a criterion violated without MPVs has no capacity; ``"exclude"``: the
        elements that violate it without MPVs are left out of it.
    max_value, resolution : float, optional
        Upper end and step of a gamma search [W] / [Wp] (defaults in the module docstring).
    store : Store or path, optional
        Source of MPV profiles (as for studies); SimBench PV profiles without one.
    progress : callable, optional
        Called with one line of text per placement.

    Returns
    -------
    HostingCapacityResult

    Raises
    ------
    ConfigError
        Bad options, an unknown grid, a grid without load buses.
    PowerFlowNotConverged
        The run without MPVs has no power-flow solution.
    """
    from mpvbench.simulate.config import check_grid
    from mpvbench.simulate.study import _open_store

    t0 = time.perf_counter()
    if param not in PARAMS:
        raise ConfigError(f"param: must be one of {', '.join(PARAMS)}, got {param!r}")
    criteria = tuple(dict.fromkeys(criteria))
    unknown = [c for c in criteria if c not in CRITERIA]
    if unknown or not criteria:
        raise ConfigError(
            f"criteria: unknown {', '.join(map(repr, unknown)) or '(none given)'}; choose from "
            + ", ".join(CRITERIA)
        )
    criteria = tuple(c for c in CRITERIA if c in criteria)
    if existing not in ("strict", "exclude"):
        raise ConfigError(f"existing: must be 'strict' or 'exclude', got {existing!r}")
    if isinstance(placements, bool) or not isinstance(placements, int) or placements < 1:
        raise ConfigError(f"placements: must be an integer >= 1, got {placements!r}")
    if scenario is None:
        if grid is None:
            raise ConfigError("give a grid (SimBench code or pandapower JSON file) or a scenario")
        scenario = default_scenario(grid)
    elif grid is not None:
        scenario = dataclasses.replace(scenario, grid=grid)
    _check_base(scenario, param)
    check_grid(scenario.grid)
    seeds = [
        s.seed
        for s in StudyConfig(
            name="hosting-capacity", base=scenario, repeats=placements, seed=seed
        ).scenarios()
    ]
    store = _open_store(store)
    values, res = (
        (None, None) if param == "beta" else _ladder(param, scenario, 0, max_value, resolution)
    )
    if param == "beta" and (max_value is not None or resolution is not None):
        _ladder(param, scenario, 1, max_value, resolution)  # raises: beta has no max / resolution
    if progress is not None:
        from mpvbench.simulate.grids import is_simbench_code

        slow = " (SimBench's files take a while to read the first time)"
        progress(
            f"{scenario.grid}: {param} search, {placements} placements, criteria "
            f"{', '.join(criteria)}" + (slow if is_simbench_code(scenario.grid) else "")
        )

    results: list[PlacementCapacity] = []
    n_load = n_mpv = 0
    sources: set[str] = set()  # where the MPV profiles came from ("store", "simbench")
    profile_notes: set[str] = set()
    for r, placement_seed in enumerate(seeds):
        t1 = time.perf_counter()
        cfg = dataclasses.replace(scenario, scenario_id=f"placement {r + 1}", seed=placement_seed)
        run = _Placement(cfg, param=param, criteria=criteria, existing=existing, store=store)
        n_load = run.n_load_buses
        if n_load == 0:
            raise ConfigError(f"grid {scenario.grid!r} has no in-service load buses for MPVs")
        if values is None:
            values, res = _ladder(param, scenario, n_load, max_value, resolution)
        run.values = values
        n_mpv = len(run.mpv_cols)
        info = run.scenario.info
        sources.add(str(info.get("profile_source", "")))
        if info.get("profile_note"):
            profile_notes.add(str(info["profile_note"]))
        caps = {c: run.capacity(c) for c in criteria}
        overall = _overall(caps, values)
        placement = PlacementCapacity(
            placement=r + 1,
            seed=int(placement_seed),
            mpv_buses=run.mpv_buses,
            criteria=caps,
            overall=overall,
            evaluations=len(run.memo),
            seconds=time.perf_counter() - t1,
        )
        results.append(placement)
        line = _progress_line(placement, param, len(seeds), n_load)
        log.info("%s", line)
        if progress is not None:
            progress(line)
    notes = [f"MPV profiles: {', '.join(sorted(sources))}", *sorted(profile_notes)]
    if param == "beta":
        notes.append(
            f"beta takes only the values n / {n_load} (one MPV per load bus): the search runs "
            "over the number of MPVs"
        )
    not_monotone = sum(not p.overall.monotone for p in results)
    if not_monotone:
        notes.append(
            f"{not_monotone} of {len(results)} placements are not monotone in {param} for some "
            "criterion: their capacity comes from a scan from below (see 'against')"
        )
    return HostingCapacityResult(
        grid=scenario.grid,
        param=param,
        criteria=criteria,
        scenario=scenario,
        seed=seed,
        existing=existing,
        values=values,
        n_load_buses=n_load,
        n_mpv=n_mpv,
        placements=results,
        seconds=time.perf_counter() - t0,
        resolution=res,
        notes=notes,
    )


def format_value(
    param: str, value: float | None, n_load_buses: int = 0, *, lower_bound: bool = False
) -> str:
    """A capacity as text: beta in % (with the number of MPVs), gamma in W / Wp.

    ``lower_bound``: no violation up to this value, the end of the range (beta: "no limit up to
    100 %"; gamma: ">= value").
    """
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if param == "beta":
        if lower_bound:
            return f"no limit up to {100 * value:.0f} %"
        text = f"{100 * value:.1f} %"
        if n_load_buses:
            text += f" ({int(round(value * n_load_buses))} MPVs)"
        return text
    return (">= " if lower_bound else "") + f"{value:g} {PARAM_UNITS[param]}"


def _progress_line(p: PlacementCapacity, param: str, n: int, n_load: int) -> str:
    parts = []
    for crit, cap in p.criteria.items():
        if cap.status in ("limited", "not_limited"):
            text = format_value(
                param, cap.capacity, n_load, lower_bound=cap.status == "not_limited"
            )
        elif cap.status == "violated_without_mpvs":
            text = "violated without MPVs"
        else:
            text = "not evaluated"
        parts.append(f"{crit} {text}{'' if cap.monotone else ' (not monotone)'}")
    binding = ",".join(p.overall.binding) or "-"
    return (
        f"placement {p.placement}/{n} (seed {p.seed}): "
        + "; ".join(parts)
        + f"; binding {binding}; {p.evaluations} runs, {p.seconds:.1f} s"
    )


# --- figure -----------------------------------------------------------------------------------------


def _utc(start: str) -> str:
    ts = pd.Timestamp(start)
    ts = ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")
    return f"{ts:%Y-%m-%d %H:%M} UTC"


def _figure(result: HostingCapacityResult) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    share = result.compliant_share()
    x = share.index.to_numpy(dtype=float)
    scale = 100.0 if result.param == "beta" else 1.0
    fig, ax = plt.subplots(figsize=(8.0, 4.8), dpi=100)
    styles = {"en50160": "-", "vde4105": "--", "line": "-.", "trafo": ":"}
    summary = result.summary().set_index("criterion")
    for crit in (*result.criteria, "all"):
        y = share[crit].to_numpy(dtype=float) * 100.0
        if np.all(np.isnan(y)):
            continue
        med = summary.loc[crit, "median"]
        bound = bool(summary.loc[crit, "median_lower_bound"])
        label = CRITERION_LABELS.get(crit, "all criteria")
        if np.isfinite(med):
            label += f": median {format_value(result.param, med, lower_bound=bound)}"
        if summary.loc[crit, "n_violated_without_mpvs"]:
            label += f" ({summary.loc[crit, 'n_violated_without_mpvs']} violated without MPVs)"
        ax.plot(
            x * scale,
            y,
            drawstyle="steps-post",
            marker="o" if len(x) <= 60 else None,
            markersize=3,
            linestyle=styles.get(crit, "-"),
            # "all" underneath, wide and pale, so that the criterion it follows stays visible
            linewidth=5.0 if crit == "all" else 1.6,
            color="0.2" if crit == "all" else None,
            alpha=0.35 if crit == "all" else 1.0,
            zorder=1 if crit == "all" else 2,
            label=label,
        )
    ax.set_ylim(-3, 103)
    ax.set_xlim(x[0] * scale, x[-1] * scale)
    ax.set_ylabel("placements still compliant [%]")
    xlabel = {
        "beta": f"MPV concentration beta [%] ({result.n_load_buses} load buses)",
        "gamma1": "microinverter limit gamma1 [W]",
        "gamma2": "module power gamma2 [Wp]",
    }[result.param]
    ax.set_xlabel(xlabel)
    s = result.scenario
    ax.set_title(
        f"{Path(result.grid).name}: hosting capacity, {len(result.placements)} placements\n"
        f"Q control {s.qcontrol.mode}, strategy {s.strategy}, {s.n_steps} steps from "
        f"{_utc(s.start)}",
        fontsize=10,
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()

"""AC power flow of every time step of a scenario, with VDE-AR-N 4105 reactive power control.

Two engines solve the same problem:

``"batched"`` (default)
    All steps at once over pandapower's own admittance model (see :mod:`mpvbench.simulate._batched`):
    the bus admittance matrix is built by pandapower once, the constant-power flow of every step is
    solved by a compiled fixed-point iteration with Q(V) solved inside the same iteration, and line,
    transformer and slack results are computed with pandapower's formulas. Exact to the tolerance
    (tests compare it with ``pandapower.runpp``) and thousands of times faster than a loop of runpp.
``"runpp"``
    The reference: one ``pandapower.runpp`` (Newton-Raphson, ``lightsim2grid=False``) per step, with
    Q(V) solved by an outer loop on q until ``|q - f(|V|)| < 1e-9 s`` per inverter at runpp's own
    voltages (the q update solves the piecewise-linear Q(V) model of
    :func:`mpvbench.simulate._batched.solve_qv_model` with the linear voltage sensitivity of the
    inverters' buses; plain substitution oscillates where many inverters share a feeder, and a
    Newton step on the active droop sections cycles between sections on steep curves).

Both engines converge for every curve and ``q_max`` that :class:`QControlConfig` accepts: the
Q(V) part has a unique solution for any non-increasing characteristic (see
:func:`~mpvbench.simulate._batched.solve_qv_model`). A step that still fails (a power flow with no
solution, e.g. an overloaded feeder) raises :class:`~mpvbench.errors.PowerFlowNotConverged`
naming the inverters furthest from their curve with their voltages.

Conventions: pandapower's. Loads consume positive power; sgens generate positive power; storages
charge with positive power. Reactive powers in :class:`PowerFlowResult` are in the generator
convention for sgens *and* storages (positive = injection into the grid). Controlled inverters
follow :class:`~mpvbench.simulate.config.QControlConfig` (see :mod:`mpvbench.simulate.qcontrol`);
the active power of an inverter for its characteristic is its feed-in: sgen ``p_mw`` or storage
``-p_mw`` (discharge positive), times the element's ``scaling``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mpvbench.errors import ConfigError, PowerFlowNotConverged
from mpvbench.simulate import qcontrol as qc
from mpvbench.simulate.config import QControlConfig

__all__ = [
    "Injections",
    "ControlledInverters",
    "PowerFlowResult",
    "solve_timeseries",
    "BACKEND",
]

#: Power flow backend of the ``runpp`` engine and of the model build (recorded in benchmarks).
BACKEND = {"algorithm": "nr", "lightsim2grid": False, "numba": True}

_CHUNK_STEPS = 4096  # steps per chunk of the batched engine (bounds temporaries of branch results)
_RUNPP_Q_TOL_REL = 1e-9  # outer Q(V) loop of the runpp engine stops at |q - f(v)| < 1e-9 s ...
#: ... plus the curve's steepest slope times the resolution of Newton-Raphson's voltages [pu]:
#: runpp stops at a power mismatch of tol_mva (1e-10 MVA), which leaves the voltages uncertain by
#: about as much in pu on LV grids; on a steep droop (5 mV) that alone moves f(v) by more than
#: 1e-9 s, and the outer loop would wait for a precision the inner solution does not have
_RUNPP_V_RES_PU = 1e-10
_RUNPP_MAX_OUTER = 200


@dataclass
class Injections:
    """Per-step element powers, pandapower sign conventions, columns in ``net.<table>.index`` order.

    Attributes
    ----------
    load_p_mw, load_q_mvar : numpy.ndarray
        (T, n_load) consumption, positive [MW], [Mvar].
    sgen_p_mw : numpy.ndarray
        (T, n_sgen) generation, positive [MW] (SimBench PV, PV at BES buses, MPVs).
    storage_p_mw : numpy.ndarray
        (T, n_storage) pandapower storage convention, positive = charging [MW].
    sgen_q_mvar, storage_q_mvar : numpy.ndarray, optional
        (T, n) reactive power of inverters that are *not* controlled, generator convention
        [Mvar]; ``None`` means 0 (MPVs feed active power only).
    """

    load_p_mw: np.ndarray
    load_q_mvar: np.ndarray
    sgen_p_mw: np.ndarray
    storage_p_mw: np.ndarray
    sgen_q_mvar: np.ndarray | None = None
    storage_q_mvar: np.ndarray | None = None

    @property
    def n_steps(self) -> int:
        """Number of time steps T."""
        return int(np.shape(self.load_p_mw)[0])


@dataclass
class ControlledInverters:
    """Which inverters follow the Q control, and their ratings.

    Attributes
    ----------
    sgen_mask : numpy.ndarray
        (n_sgen,) bool — PV inverters (never MPVs: paper Sec. VI).
    storage_mask : numpy.ndarray
        (n_storage,) bool — BES inverters.
    sgen_sn_mva, storage_sn_mva : numpy.ndarray
        (n,) apparent power rating used for eq. (3) and q_max [MVA].
    """

    sgen_mask: np.ndarray
    storage_mask: np.ndarray
    sgen_sn_mva: np.ndarray
    storage_sn_mva: np.ndarray

    @classmethod
    def from_net(cls, net, *, sgen_types: tuple[str, ...] | None = None) -> ControlledInverters:
        """All storages and the sgens (optionally only of ``sgen_types``), rated by ``sn_mva``.

        MPVs (sgen type ``"MPV"``) are never controlled.
        """
        if len(net.sgen) and "type" in net.sgen:
            sgen_type = net.sgen["type"].astype(str).to_numpy()
        else:
            sgen_type = np.full(len(net.sgen), "", dtype=object)
        mask = sgen_type != "MPV"
        if sgen_types is not None:
            mask &= np.isin(sgen_type, sgen_types)
        return cls(
            sgen_mask=np.asarray(mask, dtype=bool),
            storage_mask=np.ones(len(net.storage), dtype=bool),
            sgen_sn_mva=net.sgen.sn_mva.to_numpy(dtype=float),
            storage_sn_mva=net.storage.sn_mva.to_numpy(dtype=float),
        )


@dataclass
class PowerFlowResult:
    """Results of all steps; bus columns in ``net.bus.index`` order, elements likewise."""

    vm_pu: np.ndarray  # (T, n_bus) [pu]; NaN for buses outside the calculation
    va_degree: np.ndarray  # (T, n_bus) [degree]
    line_loading_percent: np.ndarray  # (T, n_line) [%]
    line_pl_mw: np.ndarray  # (T, n_line) [MW]
    line_i_ka: np.ndarray  # (T, n_line) [kA]
    trafo_loading_percent: np.ndarray  # (T, n_trafo) [%]
    trafo_pl_mw: np.ndarray  # (T, n_trafo) [MW]
    sgen_q_mvar: np.ndarray  # (T, n_sgen) generator convention [Mvar]
    storage_q_mvar: np.ndarray  # (T, n_storage) generator convention [Mvar]
    ext_grid_p_mw: np.ndarray  # (T, n_ext_grid) pandapower convention (supply positive) [MW]
    ext_grid_q_mvar: np.ndarray  # (T, n_ext_grid) [Mvar]
    iterations: np.ndarray  # (T,) int
    engine: str  # "batched" | "runpp"


@dataclass
class _Inverters:
    """Controlled inverters of both tables, stacked (sgens first), with their per-step setpoints."""

    table: np.ndarray  # (n_c,) "sgen" | "storage"
    element: np.ndarray  # (n_c,) position in the element table
    sn_mva: np.ndarray  # (n_c,)
    q_max_mvar: np.ndarray  # (n_c,)
    p_feed_mw: np.ndarray  # (T, n_c)
    cap_mvar: np.ndarray  # (T, n_c) capability limit, eq. (3)
    q_fixed_mvar: np.ndarray | None  # (T, n_c) for p-dependent modes, None for Q(V)
    vm_err_pu: np.ndarray  # (T, n_c)


def _check_shapes(net, inj: Injections, ctrl: ControlledInverters) -> None:
    t = inj.n_steps
    for name, table in (
        ("load_p_mw", "load"),
        ("load_q_mvar", "load"),
        ("sgen_p_mw", "sgen"),
        ("storage_p_mw", "storage"),
        ("sgen_q_mvar", "sgen"),
        ("storage_q_mvar", "storage"),
    ):
        arr = getattr(inj, name)
        if arr is None:
            continue
        if np.shape(arr) != (t, len(net[table])):
            raise ConfigError(
                f"injections.{name} has shape {np.shape(arr)}, expected ({t}, {len(net[table])}) "
                f"(steps x net.{table} rows)"
            )
    for name, table in (
        ("sgen_mask", "sgen"),
        ("storage_mask", "storage"),
        ("sgen_sn_mva", "sgen"),
        ("storage_sn_mva", "storage"),
    ):
        if np.shape(getattr(ctrl, name)) != (len(net[table]),):
            raise ConfigError(f"controlled.{name} must have one entry per net.{table} row")


def _inverters(
    net, inj: Injections, ctrl: ControlledInverters, qcfg: QControlConfig, rng
) -> _Inverters:
    """Stack the controlled inverters and compute what their Q control needs per step."""
    sg = np.flatnonzero(np.asarray(ctrl.sgen_mask, dtype=bool))
    st = np.flatnonzero(np.asarray(ctrl.storage_mask, dtype=bool))
    t = inj.n_steps
    sg_scale = net.sgen.scaling.to_numpy(dtype=float)[sg] if len(sg) else np.zeros(0)
    st_scale = net.storage.scaling.to_numpy(dtype=float)[st] if len(st) else np.zeros(0)
    p_feed = np.concatenate(
        [
            np.asarray(inj.sgen_p_mw, dtype=float).reshape(t, -1)[:, sg] * sg_scale,
            -np.asarray(inj.storage_p_mw, dtype=float).reshape(t, -1)[:, st] * st_scale,
        ],
        axis=1,
    )
    sn = np.concatenate(
        [
            np.asarray(ctrl.sgen_sn_mva, dtype=float)[sg],
            np.asarray(ctrl.storage_sn_mva, dtype=float)[st],
        ]
    )
    if np.any(~np.isfinite(sn)) or np.any(sn <= 0):
        raise ConfigError(
            "controlled inverters need a positive, finite apparent power rating sn_mva"
        )
    if qcfg.q_max_pu is None:
        q_max = qc.default_q_max(sn)
    else:
        q_max = float(qcfg.q_max_pu) * sn
    cap = qc.capability_q_mvar(p_feed, sn)
    p_pu = p_feed / sn
    q_fixed = None
    if qcfg.mode == "none":
        q_fixed = np.zeros_like(p_feed)
    elif qcfg.mode == "cosphi_p":
        c2 = qc.default_cosphi_limit(sn) if qcfg.c2 is None else np.full_like(sn, float(qcfg.c2))
        q_fixed = qc.q_of_p(p_pu, p1=qcfg.p1_pu, p2=qcfg.p2_pu, c1=qcfg.c1, c2=c2) * sn
        q_fixed = np.clip(q_fixed, -cap, cap)
    elif qcfg.mode == "fixed_cosphi":
        q_fixed = qc.q_fixed_cosphi(p_pu, cosphi=qcfg.cosphi, p_threshold=qcfg.p_threshold_pu) * sn
        q_fixed = np.clip(q_fixed, -cap, cap)
    elif qcfg.mode == "qv":
        # validate the points once
        qc.q_of_v(1.0, v1=qcfg.v1_pu, v2=qcfg.v2_pu, v3=qcfg.v3_pu, v4=qcfg.v4_pu, q_max=1.0)
    else:
        raise ConfigError(f"unknown Q control mode {qcfg.mode!r}")
    vm_err = np.zeros_like(p_feed)
    if qcfg.mode == "qv" and qcfg.vm_error_sigma_pu > 0:
        if rng is None:
            raise ConfigError(
                "qcontrol.vm_error_sigma_pu > 0 needs a seeded numpy Generator: pass rng="
            )
        vm_err = rng.normal(0.0, float(qcfg.vm_error_sigma_pu), size=p_feed.shape)
    return _Inverters(
        table=np.array(["sgen"] * len(sg) + ["storage"] * len(st)),
        element=np.concatenate([sg, st]).astype(np.int64),
        sn_mva=sn,
        q_max_mvar=q_max,
        p_feed_mw=p_feed,
        cap_mvar=cap,
        q_fixed_mvar=q_fixed,
        vm_err_pu=vm_err,
    )


def _base_q(inj: Injections, net, table: str) -> np.ndarray:
    arr = inj.sgen_q_mvar if table == "sgen" else inj.storage_q_mvar
    if arr is None:
        return np.zeros((inj.n_steps, len(net[table])))
    return np.asarray(arr, dtype=float)


def solve_timeseries(
    net,
    injections: Injections,
    *,
    qcontrol: QControlConfig,
    controlled: ControlledInverters,
    engine: str = "batched",
    rng: np.random.Generator | None = None,
    scenario_id: str = "",
    tol_mva: float = 1e-10,
    max_iter: int = 50,
) -> PowerFlowResult:
    """Solve the AC power flow of every time step, with the inverters' reactive power control.

    Parameters
    ----------
    net : pandapowerNet
        The grid; not modified.
    injections : Injections
        Per-step element powers (T steps).
    qcontrol : QControlConfig
        Reactive power control mode and characteristic of the controlled inverters.
    controlled : ControlledInverters
        Which sgens and storages follow the control, and their ratings.
    engine : {"batched", "runpp"}
        Batched solver (default) or the pandapower reference loop.
    rng : numpy.random.Generator, optional
        Source of the voltage measurement error (needed when ``qcontrol.vm_error_sigma_pu > 0``).
    scenario_id : str
        Named in errors.
    tol_mva : float
        Largest bus power mismatch of a converged step [MVA]; for Q(V) also the largest
        ``|q - f(|V|)|`` [Mvar] of the batched engine.
    max_iter : int
        Iteration limit per step (batched: fixed-point iterations; runpp: Newton iterations).

    Returns
    -------
    PowerFlowResult

    Raises
    ------
    PowerFlowNotConverged
        A step did not converge; ``.step`` is the first such step, ``.scenario`` the scenario.
    ConfigError
        Inconsistent shapes or options.
    """
    _check_shapes(net, injections, controlled)
    inv = _inverters(net, injections, controlled, qcontrol, rng)
    if engine == "batched":
        return _solve_batched(net, injections, inv, qcontrol, scenario_id, tol_mva, max_iter)
    if engine == "runpp":
        return _solve_runpp(net, injections, inv, qcontrol, scenario_id, tol_mva, max_iter)
    raise ConfigError(f"unknown engine {engine!r}: choose 'batched' or 'runpp'")


def _qv(vm_pu, qcfg: QControlConfig, q_max, cap):
    """Q(V) characteristic clipped to the capability limit [Mvar]."""
    f = qc.q_of_v(vm_pu, v1=qcfg.v1_pu, v2=qcfg.v2_pu, v3=qcfg.v3_pu, v4=qcfg.v4_pu, q_max=q_max)
    return np.clip(f, -cap, cap)


def _qv_detail(net, inv, idx, vm_pu, q_mvar, f_mvar, n_show: int = 3) -> str:
    """``": furthest from their curve: sgen 3 at bus 12 (|V| 1.0712 pu, q ..., curve ...)"``."""
    res = np.abs(np.asarray(f_mvar) - np.asarray(q_mvar))
    order = np.argsort(-res, kind="stable")[:n_show]
    parts = []
    for k in order:
        table, el = str(inv.table[idx[k]]), int(inv.element[idx[k]])
        name, bus = net[table].index[el], net[table].bus.iat[el]
        parts.append(
            f"{table} {name} at bus {bus} (|V| {vm_pu[k]:.6f} pu, q {q_mvar[k]:.6g} Mvar, "
            f"curve {f_mvar[k]:.6g} Mvar)"
        )
    return "; inverters furthest from their Q(V) curve: " + ", ".join(parts) if parts else ""


# --------------------------------------------------------------------------------------- batched


def _solve_batched(net, inj, inv, qcfg, scenario_id, tol_mva, max_iter) -> PowerFlowResult:
    from mpvbench.simulate import _batched as bt

    model = bt.build_model(net)
    if int(net.ext_grid.in_service.sum()) != 1:
        raise ConfigError("the batched engine needs exactly one in-service ext_grid")
    t_all = inj.n_steps
    base = model.base_mva
    n_bus = model.n_bus

    # element -> bus sums with the elements' scaling; out-of-service elements drop out. The bus
    # injections are assembled chunk by chunk so that no (T, n_element) complex array is built.
    is_sg = inv.table == "sgen"
    sg_el = inv.element[is_sg]
    st_el = inv.element[~is_sg]
    incidence = {}
    for table in ("load", "sgen", "storage"):
        b = model.elem_bus[table]
        ok = np.flatnonzero(b >= 0)
        w = model.elem_scaling[table][ok]
        incidence[table] = sp.csr_matrix((w, (b[ok], ok)), shape=(n_bus, len(b)))
    # base q of the uncontrolled inverters (generator convention, scaled like p); controlled: 0
    sgen_q_base = np.array(_base_q(inj, net, "sgen"), dtype=float)
    sto_q_base = np.array(_base_q(inj, net, "storage"), dtype=float)
    sgen_q_base[:, sg_el] = 0.0
    sto_q_base[:, st_el] = 0.0
    load_p = np.asarray(inj.load_p_mw, float)
    load_q = np.asarray(inj.load_q_mvar, float)
    sgen_p = np.asarray(inj.sgen_p_mw, float)
    sto_p = np.asarray(inj.storage_p_mw, float)

    def bus_injection(sl):
        def bsum(table, values):
            return incidence[table] @ values[sl].T  # (n_bus, t)

        p_bus = bsum("sgen", sgen_p) - bsum("load", load_p) - bsum("storage", sto_p)
        q_bus = bsum("sgen", sgen_q_base) - bsum("load", load_q) + bsum("storage", sto_q_base)
        return (p_bus + 1j * q_bus).T

    inv_bus = np.empty(len(inv.element), dtype=np.int64)
    inv_bus[is_sg] = model.elem_bus["sgen"][sg_el]
    inv_bus[~is_sg] = model.elem_bus["storage"][st_el]
    active = inv_bus >= 0
    at_slack = active & (inv_bus == model.ref)
    in_kernel = active & ~at_slack
    q_ctrl = np.zeros((t_all, len(inv.element)))

    if qcfg.mode != "qv":
        q_ctrl[:, active] = inv.q_fixed_mvar[:, active]
    elif at_slack.any():
        vm_ref = abs(model.v_ref)
        qv = qc.q_of_v(
            vm_ref + inv.vm_err_pu[:, at_slack],
            v1=qcfg.v1_pu,
            v2=qcfg.v2_pu,
            v3=qcfg.v3_pu,
            v4=qcfg.v4_pu,
            q_max=inv.q_max_mvar[at_slack],
        )
        q_ctrl[:, at_slack] = np.clip(qv, -inv.cap_mvar[:, at_slack], inv.cap_mvar[:, at_slack])

    ctrl_idx = np.flatnonzero(in_kernel) if qcfg.mode == "qv" else np.zeros(0, dtype=np.int64)
    fixed_idx = np.flatnonzero(active & ~np.isin(np.arange(len(active)), ctrl_idx))
    ctrl_pos = model.pos_in_pq[inv_bus[ctrl_idx]] if len(ctrl_idx) else np.zeros(0, np.int64)
    kmat = bt.sensitivity(model, ctrl_pos) * base  # per unit of the system base

    vm = np.full((t_all, len(net.bus)), np.nan)
    va = np.full((t_all, len(net.bus)), np.nan)
    n_line, n_trafo = len(net.line), len(net.trafo)
    line_loading = np.zeros((t_all, n_line))
    line_pl = np.zeros((t_all, n_line))
    line_i = np.zeros((t_all, n_line))
    trafo_loading = np.zeros((t_all, n_trafo))
    trafo_pl = np.zeros((t_all, n_trafo))
    eg_p = np.zeros((t_all, len(net.ext_grid)))
    eg_q = np.zeros((t_all, len(net.ext_grid)))
    iters = np.zeros(t_all, dtype=np.int64)
    eg_pos = int(np.flatnonzero(net.ext_grid.in_service.to_numpy())[0])
    bus_ok = model.bus_ppci >= 0
    pq = model.pq
    qv_points = (qcfg.v1_pu, qcfg.v2_pu, qcfg.v3_pu, qcfg.v4_pu)
    # the slack's row of Ybus, sparse: a dense BLAS product of a (T, n_bus) complex block with
    # one row costs milliseconds when BLAS threads compete for the cores
    slack_row = model.ybus[model.ref]

    for c0 in range(0, t_all, _CHUNK_STEPS):
        c1 = min(t_all, c0 + _CHUNK_STEPS)
        sl = slice(c0, c1)
        s_bus = bus_injection(sl)
        fixed_q = np.zeros((c1 - c0, n_bus), dtype=complex)
        if len(fixed_idx):
            np.add.at(fixed_q.T, inv_bus[fixed_idx], 1j * q_ctrl[sl][:, fixed_idx].T)
        s_bus = (s_bus + fixed_q) / base + model.s_other
        v_pq, q_pu, it = bt.solve_steps(
            model,
            s_bus[:, pq],
            ctrl_pos=ctrl_pos,
            q_max=inv.q_max_mvar[ctrl_idx] / base * np.ones((c1 - c0, 1)),
            q_cap=inv.cap_mvar[sl][:, ctrl_idx] / base,
            vm_err=inv.vm_err_pu[sl][:, ctrl_idx],
            kmat=kmat,
            qv_points=qv_points,
            tol=tol_mva / base,
            max_iter=max_iter,
        )
        bad = np.flatnonzero(it < 0)
        if len(bad):
            step = int(c0 + bad[0])
            detail = ""
            if len(ctrl_idx):
                vm_c = np.abs(v_pq[bad[0], ctrl_pos]) + inv.vm_err_pu[step, ctrl_idx]
                f = _qv(vm_c, qcfg, inv.q_max_mvar[ctrl_idx], inv.cap_mvar[step, ctrl_idx])
                detail = _qv_detail(net, inv, ctrl_idx, vm_c, q_pu[bad[0]] * base, f)
            raise PowerFlowNotConverged(
                f"AC power flow of scenario {scenario_id!r} did not converge at step {step} "
                f"within {max_iter} iterations (tolerance {tol_mva} MVA, batched engine){detail}",
                scenario=scenario_id,
                step=step,
            )
        iters[sl] = it
        if len(ctrl_idx):
            q_ctrl[sl, ctrl_idx] = q_pu * base
        v_full = np.empty((c1 - c0, n_bus), dtype=complex)
        v_full[:, model.ref] = model.v_ref
        v_full[:, pq] = v_pq
        vm[sl][:, bus_ok] = np.abs(v_full[:, model.bus_ppci[bus_ok]])
        va[sl][:, bus_ok] = np.angle(v_full[:, model.bus_ppci[bus_ok]], deg=True)
        br = bt.branch_results(model, v_full)
        if model.line_range is not None and n_line:
            f, t = model.line_range
            i_ka = np.maximum(br["i_from_ka"][:, f:t], br["i_to_ka"][:, f:t])
            i_max = (net.line.max_i_ka * net.line.df * net.line.parallel).to_numpy(float)
            line_i[sl] = i_ka
            line_loading[sl] = i_ka / i_max * 100.0
            line_pl[sl] = (br["s_from"][:, f:t] + br["s_to"][:, f:t]).real
        if model.trafo_range is not None and n_trafo:
            f, t = model.trafo_range
            tr = net.trafo
            ld = (
                np.maximum(
                    br["i_from_ka"][:, f:t] * tr.vn_hv_kv.to_numpy(float),
                    br["i_to_ka"][:, f:t] * tr.vn_lv_kv.to_numpy(float),
                )
                * np.sqrt(3)
                / tr.sn_mva.to_numpy(float)
                * 100.0
            )
            trafo_loading[sl] = ld / tr.parallel.to_numpy(float) / tr.df.to_numpy(float)
            trafo_pl[sl] = (br["s_from"][:, f:t] + br["s_to"][:, f:t]).real
        # slack: computed injection minus the specified injections at the slack bus
        s_calc = model.v_ref * np.conj(slack_row @ v_full.T) * base
        s_eg = s_calc - s_bus[:, model.ref] * base
        eg_p[sl, eg_pos] = s_eg.real
        eg_q[sl, eg_pos] = s_eg.imag

    sgen_q_out = sgen_q_base * model.elem_scaling["sgen"] * (model.elem_bus["sgen"] >= 0)
    sto_q_out = sto_q_base * model.elem_scaling["storage"] * (model.elem_bus["storage"] >= 0)
    if len(inv.element):
        q_act = np.where(active, q_ctrl, 0.0)
        sgen_q_out[:, sg_el] = q_act[:, is_sg]
        sto_q_out[:, st_el] = q_act[:, ~is_sg]
    return PowerFlowResult(
        vm_pu=vm,
        va_degree=va,
        line_loading_percent=line_loading,
        line_pl_mw=line_pl,
        line_i_ka=line_i,
        trafo_loading_percent=trafo_loading,
        trafo_pl_mw=trafo_pl,
        sgen_q_mvar=sgen_q_out,
        storage_q_mvar=sto_q_out,
        ext_grid_p_mw=eg_p,
        ext_grid_q_mvar=eg_q,
        iterations=iters,
        engine="batched",
    )


# ----------------------------------------------------------------------------------------- runpp


def _solve_runpp(net, inj, inv, qcfg, scenario_id, tol_mva, max_iter) -> PowerFlowResult:
    import pandapower as pp

    net = copy.deepcopy(net)
    t_all = inj.n_steps
    n_bus = len(net.bus)
    is_sg = inv.table == "sgen"
    sg_el = inv.element[is_sg]
    st_el = inv.element[~is_sg]
    sgen_scale = net.sgen.scaling.to_numpy(float)
    sto_scale = net.storage.scaling.to_numpy(float)
    sgen_q = _base_q(inj, net, "sgen")
    sto_q = _base_q(inj, net, "storage")
    bus_pos = {b: i for i, b in enumerate(net.bus.index)}
    inv_bus = np.array(
        [bus_pos[net[tab].bus.iat[el]] for tab, el in zip(inv.table, inv.element)],
        dtype=np.int64,
    )
    inv_active = np.array(
        [bool(net[tab].in_service.iat[el]) for tab, el in zip(inv.table, inv.element)], dtype=bool
    )

    out = {
        "vm": np.full((t_all, n_bus), np.nan),
        "va": np.full((t_all, n_bus), np.nan),
        "ll": np.zeros((t_all, len(net.line))),
        "lp": np.zeros((t_all, len(net.line))),
        "li": np.zeros((t_all, len(net.line))),
        "tl": np.zeros((t_all, len(net.trafo))),
        "tp": np.zeros((t_all, len(net.trafo))),
        "sq": np.zeros((t_all, len(net.sgen))),
        "stq": np.zeros((t_all, len(net.storage))),
        "ep": np.zeros((t_all, len(net.ext_grid))),
        "eq": np.zeros((t_all, len(net.ext_grid))),
        "it": np.zeros(t_all, dtype=np.int64),
    }

    def set_q(q):
        sq = sgen_q[t].copy()
        stq = sto_q[t].copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            sq[sg_el] = np.where(sgen_scale[sg_el] != 0, q[is_sg] / sgen_scale[sg_el], 0.0)
            stq[st_el] = np.where(sto_scale[st_el] != 0, q[~is_sg] / sto_scale[st_el], 0.0)
        net.sgen["q_mvar"] = sq
        net.storage["q_mvar"] = -stq  # pandapower storage: load convention

    from mpvbench.simulate import _batched as bt

    k_mat = np.zeros((len(inv.element), len(inv.element)))
    qv_points = (qcfg.v1_pu, qcfg.v2_pu, qcfg.v3_pu, qcfg.v4_pu)
    q_tol = _RUNPP_Q_TOL_REL * inv.sn_mva
    if qcfg.mode == "qv":
        narrowest = min(qcfg.v2_pu - qcfg.v1_pu, qcfg.v4_pu - qcfg.v3_pu)
        q_tol = q_tol + inv.q_max_mvar / narrowest * _RUNPP_V_RES_PU
    if qcfg.mode == "qv" and len(inv.element):
        # voltage sensitivity of the inverters' buses to their q (only to speed up the outer loop;
        # convergence is judged on runpp's voltages alone)
        model = bt.build_model(net)
        el_bus = np.array(
            [model.elem_bus[tab][el] for tab, el in zip(inv.table, inv.element)], dtype=np.int64
        )
        pos = np.where(el_bus >= 0, model.pos_in_pq[np.maximum(el_bus, 0)], -1)
        ok = np.flatnonzero(pos >= 0)
        k_mat[np.ix_(ok, ok)] = bt.sensitivity(model, pos[ok]) / model.base_mva

    init = "dc"

    def run():
        nonlocal init
        try:
            pp.runpp(
                net,
                algorithm="nr",
                tolerance_mva=tol_mva,
                calculate_voltage_angles=True,
                init=init,
                max_iteration=max_iter,
                lightsim2grid=False,
                numba=True,
            )
        except pp.LoadflowNotConverged as exc:
            raise PowerFlowNotConverged(
                f"AC power flow of scenario {scenario_id!r} did not converge at step {t} "
                f"(pandapower runpp: {exc})",
                scenario=scenario_id,
                step=t,
            ) from exc
        init = "results"

    for t in range(t_all):
        net.load["p_mw"] = np.asarray(inj.load_p_mw[t], float)
        net.load["q_mvar"] = np.asarray(inj.load_q_mvar[t], float)
        net.sgen["p_mw"] = np.asarray(inj.sgen_p_mw[t], float)
        net.storage["p_mw"] = np.asarray(inj.storage_p_mw[t], float)
        if qcfg.mode != "qv":
            q = np.where(inv_active, inv.q_fixed_mvar[t], 0.0)
            set_q(q)
            run()
        else:
            q = np.zeros(len(inv.element))
            for outer in range(_RUNPP_MAX_OUTER + 1):
                set_q(q)
                run()
                vm_c = net.res_bus.vm_pu.to_numpy()[inv_bus] + inv.vm_err_pu[t]
                f = _qv(vm_c, qcfg, inv.q_max_mvar, inv.cap_mvar[t])
                f = np.where(inv_active, f, 0.0)
                res = np.abs(f - q)
                if np.all(res < q_tol):
                    break
                if outer == _RUNPP_MAX_OUTER:
                    detail = _qv_detail(net, inv, np.arange(len(q)), vm_c, q, f)
                    raise PowerFlowNotConverged(
                        f"Q(V) loop of scenario {scenario_id!r} did not converge at step {t} "
                        f"(runpp engine, {_RUNPP_MAX_OUTER} outer iterations){detail}",
                        scenario=scenario_id,
                        step=t,
                    )
                # next q: the piecewise-linear model q = f(|V| + K'(q_new - q)) solved exactly
                vm_now = net.res_bus.vm_pu.to_numpy()[inv_bus]
                a_off = vm_c - k_mat @ (q / vm_now)
                cap_t = np.where(inv_active, inv.cap_mvar[t], 0.0)
                q = q.copy()
                bt.solve_qv_model(
                    a_off,
                    k_mat,
                    vm_now,
                    q,
                    inv.q_max_mvar,
                    cap_t,
                    *qv_points,
                    1e-3 * float(q_tol.min()),
                    1000,
                )
        out["vm"][t] = net.res_bus.vm_pu.to_numpy()
        out["va"][t] = net.res_bus.va_degree.to_numpy()
        out["ll"][t] = net.res_line.loading_percent.to_numpy()
        out["lp"][t] = net.res_line.pl_mw.to_numpy()
        out["li"][t] = net.res_line.i_ka.to_numpy()
        out["tl"][t] = net.res_trafo.loading_percent.to_numpy()
        out["tp"][t] = net.res_trafo.pl_mw.to_numpy()
        sq = sgen_q[t] * sgen_scale
        stq = sto_q[t] * sto_scale
        sq[sg_el] = q[is_sg]
        stq[st_el] = q[~is_sg]
        out["sq"][t] = np.where(net.sgen.in_service.to_numpy(), sq, 0.0)
        out["stq"][t] = np.where(net.storage.in_service.to_numpy(), stq, 0.0)
        out["ep"][t] = net.res_ext_grid.p_mw.to_numpy()
        out["eq"][t] = net.res_ext_grid.q_mvar.to_numpy()
        out["it"][t] = int(net._ppc["iterations"])
    return PowerFlowResult(
        vm_pu=out["vm"],
        va_degree=out["va"],
        line_loading_percent=out["ll"],
        line_pl_mw=out["lp"],
        line_i_ka=out["li"],
        trafo_loading_percent=out["tl"],
        trafo_pl_mw=out["tp"],
        sgen_q_mvar=out["sq"],
        storage_q_mvar=out["stq"],
        ext_grid_p_mw=out["ep"],
        ext_grid_q_mvar=out["eq"],
        iterations=out["it"],
        engine="runpp",
    )

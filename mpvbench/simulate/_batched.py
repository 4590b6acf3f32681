"""Batched AC power flow over pandapower's own admittance model (internal to the engine).

The network model (bus admittance matrix with transformer ratios, phase shifts, line charging and
shunts; branch matrices Yf/Yt; bus ordering and element lookups) is taken from pandapower after one
``runpp``, so switches, out-of-service elements and isolated buses are handled exactly as pandapower
handles them. Only the constant-power injections change between time steps, so every step is solved
with the fixed-point (Z-bus) iteration

    V_pq = w + Ypp^-1 conj(S(V) / V_pq),     w = -Ypp^-1 Yps V_slack,

where ``Ypp`` is factorised once (sparse LU, no fill-in on radial grids). Q(V)-controlled inverters
are solved inside the same iteration: after each voltage update their reactive powers solve the
piecewise-linear model ``q = f(|V| + K'(q_new - q))`` exactly (:func:`solve_qv_model`), with the
constant sensitivity ``K'_ij = d|V_i|/dq_j ~ Im(Z_ij) / |V_j|`` (``Z = Ypp^-1``). Solving the model
over all sections of the curve at once (not a Newton step on the sections active now) keeps the
joint iteration contracting for every slope: plain substitution oscillates where the droop gain of
many inverters on one feeder is high, and a Newton step cycles between sections on steep curves. A step has converged when the largest bus power
mismatch is below the tolerance and every controlled inverter's q equals its characteristic at the
solved voltage within the same tolerance. Steps are independent (no state carried), so results do
not depend on how the horizon is chunked. The kernel is compiled with numba and runs steps in
parallel.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace

import numba
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from mpvbench.errors import ConfigError
from mpvbench.simulate._numba_cache import njit

__all__ = ["NetworkModel", "build_model", "solve_steps", "solve_qv_model", "branch_results"]

# pandapower's internal (pypower) column indices
_BUS_VM = 7
_BUS_VA = 8
_BUS_BASE_KV = 9
_BUS_PD = 2
_BUS_QD = 3


@dataclass
class NetworkModel:
    """Everything the batched solver needs, in pandapower's internal (ppci) bus order."""

    n_bus: int  # ppci buses
    base_mva: float
    ref: int  # slack bus (ppci index)
    pq: np.ndarray  # non-slack buses (ppci indices)
    v_ref: complex  # slack voltage [pu]
    ybus: sp.csr_matrix
    ypp: sp.csr_matrix
    w: np.ndarray  # (n_pq,) no-load voltages [pu]
    lu_l: sp.csc_matrix
    lu_u: sp.csc_matrix
    perm_r: np.ndarray
    perm_c: np.ndarray
    lu: object  # scipy SuperLU (for sensitivities)
    yf: sp.csr_matrix
    yt: sp.csr_matrix
    f_bus: np.ndarray  # ppci from bus per in-service branch
    t_bus: np.ndarray
    branch_is: np.ndarray  # (n_branch_ppc,) bool
    base_kv: np.ndarray  # (n_bus,)
    bus_ppci: np.ndarray  # (len(net.bus),) ppci index, -1 when the bus is not in the calculation
    line_range: tuple[int, int] | None
    trafo_range: tuple[int, int] | None
    elem_bus: dict[str, np.ndarray]  # element table -> ppci bus per element (-1: not in service)
    elem_scaling: dict[str, np.ndarray]
    s_other: np.ndarray  # (n_bus,) constant injections of other elements [pu]
    pos_in_pq: np.ndarray  # (n_bus,) position of a ppci bus in pq, -1 for the slack


# tables that do not change the admittance model, the bus ordering or the constant injections of
# "other" elements (wards, motors, ...): loads, sgens and storages are mapped per call
_NOT_STRUCTURAL = {"load", "sgen", "storage", "profiles", "controller", "measurement", "group"}
_STRUCTURE_CACHE: dict[str, NetworkModel] = {}
_STRUCTURE_CACHE_SIZE = 16


def _structure_key(net) -> str | None:
    """Fingerprint of every table but load/sgen/storage (and results); None if not hashable."""
    import hashlib

    import pandas as pd

    h = hashlib.blake2b(digest_size=20)
    h.update(repr((float(net.sn_mva), float(net.get("f_hz", 50.0)))).encode())
    try:
        for key in sorted(k for k in net.keys() if isinstance(k, str)):
            if key in _NOT_STRUCTURAL or key.startswith(("res_", "_")) or key.endswith("_cost"):
                continue
            df = net[key]
            if not isinstance(df, pd.DataFrame) or len(df) == 0:
                continue
            h.update(f"\x1e{key}\x1e{tuple(df.columns)!r}".encode())
            for arr in [df.index.to_numpy()] + [df[col].to_numpy() for col in df.columns]:
                if arr.dtype.kind in "biuf":
                    h.update(np.ascontiguousarray(arr).tobytes())
                else:
                    h.update("\x1f".join(map(str, arr.tolist())).encode())
    except (TypeError, ValueError):  # e.g. a non-integer index: no caching
        return None
    return h.hexdigest()


def build_model(net, *, use_cache: bool = True) -> NetworkModel:
    """Build the batched model of ``net`` from pandapower's internal model.

    Runs ``pandapower.runpp`` once on a copy of ``net`` (Newton-Raphson, voltage angles on,
    lightsim2grid off) to let pandapower fuse switches, drop out-of-service elements and build the
    admittance matrices. The structural part (everything but the load, sgen and storage tables) is
    cached by a fingerprint of the tables, so the scenarios of a sweep on one grid build it once;
    the element mapping is rebuilt on every call.

    Raises
    ------
    ConfigError
        If the net has features the batched engine does not model (voltage-dependent loads,
        voltage-controlled generators, several slack buses); use ``engine="runpp"`` then.
    """
    _check_supported(net)
    key = _structure_key(net) if use_cache else None
    struct = _STRUCTURE_CACHE.get(key) if key is not None else None
    if struct is None:
        struct = _build_structure(net)
        if key is not None:
            if len(_STRUCTURE_CACHE) >= _STRUCTURE_CACHE_SIZE:
                _STRUCTURE_CACHE.pop(next(iter(_STRUCTURE_CACHE)))
            _STRUCTURE_CACHE[key] = struct
    elem_bus: dict[str, np.ndarray] = {}
    elem_scaling: dict[str, np.ndarray] = {}
    for table in ("load", "sgen", "storage"):
        df = net[table]
        if len(df) == 0:
            elem_bus[table] = np.zeros(0, dtype=np.int64)
            elem_scaling[table] = np.zeros(0)
            continue
        bus_pos = net.bus.index.get_indexer(df.bus.to_numpy())
        b = np.where(bus_pos >= 0, struct.bus_ppci[np.maximum(bus_pos, 0)], -1)
        ok = df.in_service.to_numpy(dtype=bool) & (b >= 0)
        elem_bus[table] = np.where(ok, b, -1).astype(np.int64)
        elem_scaling[table] = df.scaling.to_numpy(dtype=float)
    return replace(struct, elem_bus=elem_bus, elem_scaling=elem_scaling)


def _check_supported(net) -> None:
    for table in ("load",):
        for col in (
            "const_z_p_percent",
            "const_i_p_percent",
            "const_z_q_percent",
            "const_i_q_percent",
            "const_z_percent",
            "const_i_percent",
        ):
            if col in net[table] and (np.abs(net[table][col].fillna(0).to_numpy()) > 0).any():
                raise ConfigError(
                    f"net.{table}.{col} is non-zero: the batched engine models constant-power loads "
                    "only; use engine='runpp'"
                )
    if len(net.gen) and net.gen.in_service.any():
        raise ConfigError("net has in-service gens (PV buses): use engine='runpp'")


def _build_structure(net) -> NetworkModel:
    import pandapower as pp
    from pandapower.pypower.idx_bus import BUS_TYPE, REF

    light = copy.copy(net)  # shallow: drop the (large) SimBench profiles before the deep copy
    if "profiles" in light:
        light["profiles"] = {}
    net = copy.deepcopy(light)
    # numba=False: this power flow only makes pandapower build its internal model, and its
    # numba-compiled Ybus and Newton code (not cached on disk by pandapower) would cost every new
    # process seconds of compiling; the admittance matrices are the same either way
    pp.runpp(
        net,
        algorithm="nr",
        calculate_voltage_angles=True,
        init="dc",
        lightsim2grid=False,
        numba=False,
        tolerance_mva=1e-8,
        max_iteration=30,
    )
    ppci = net._ppc["internal"]  # pandapower keeps the internal ppc (ppci) here
    bus = ppci["bus"]
    n_bus = bus.shape[0]
    refs = np.flatnonzero(bus[:, BUS_TYPE] == REF)
    if len(refs) != 1:
        raise ConfigError(
            f"the batched engine needs exactly one slack bus, the net has {len(refs)}: "
            "use engine='runpp'"
        )
    ref = int(refs[0])
    pq = np.setdiff1d(np.arange(n_bus), [ref])
    base_mva = float(ppci["baseMVA"])
    ybus = sp.csr_matrix(ppci["Ybus"])
    ypp = ybus[pq][:, pq].tocsr()
    yps = ybus[pq][:, [ref]].toarray()[:, 0]
    v_ref = complex(bus[ref, _BUS_VM] * np.exp(1j * np.deg2rad(bus[ref, _BUS_VA])))
    lu = splu(ypp.tocsc(), permc_spec="MMD_AT_PLUS_A")
    w = -lu.solve((yps * v_ref).astype(complex))

    n_pp_bus = len(net.bus)
    lookup = net._pd2ppc_lookups["bus"]
    bus_ppci = np.asarray(lookup[net.bus.index.to_numpy()], dtype=np.int64)
    bus_ppci = np.where((bus_ppci >= 0) & (bus_ppci < n_bus), bus_ppci, -1)
    assert len(bus_ppci) == n_pp_bus

    elem_bus: dict[str, np.ndarray] = {}
    elem_scaling: dict[str, np.ndarray] = {}
    s_mine = np.zeros(n_bus, dtype=complex)
    sign = {"load": -1.0, "sgen": 1.0, "storage": -1.0}
    for table in ("load", "sgen", "storage"):
        df = net[table]
        if len(df) == 0:
            elem_bus[table] = np.zeros(0, dtype=np.int64)
            elem_scaling[table] = np.zeros(0)
            continue
        is_el = np.asarray(net._is_elements[table], dtype=bool)
        b = np.asarray(lookup[df.bus.to_numpy()], dtype=np.int64)
        ok = is_el & (b >= 0) & (b < n_bus)
        b = np.where(ok, b, -1)
        scaling = df.scaling.to_numpy(dtype=float)
        elem_bus[table] = b
        elem_scaling[table] = scaling
        s_el = (df.p_mw.to_numpy(dtype=float) + 1j * df.q_mvar.to_numpy(dtype=float)) * scaling
        np.add.at(s_mine, b[ok], sign[table] * s_el[ok])
    s_spec = -(bus[:, _BUS_PD] + 1j * bus[:, _BUS_QD])
    s_other = (s_spec - s_mine) / base_mva
    s_other[np.abs(s_other) < 1e-12] = 0.0

    pos_in_pq = np.full(n_bus, -1, dtype=np.int64)
    pos_in_pq[pq] = np.arange(len(pq))

    branch_is = np.asarray(ppci["branch_is"], dtype=bool)
    f_bus = ppci["branch"][:, 0].real.astype(np.int64)
    t_bus = ppci["branch"][:, 1].real.astype(np.int64)
    branch_lookup = net._pd2ppc_lookups["branch"]
    return NetworkModel(
        n_bus=n_bus,
        base_mva=base_mva,
        ref=ref,
        pq=pq,
        v_ref=v_ref,
        ybus=ybus,
        ypp=ypp,
        w=w,
        lu_l=lu.L.tocsc(),
        lu_u=lu.U.tocsc(),
        perm_r=np.asarray(lu.perm_r, dtype=np.int64),
        perm_c=np.asarray(lu.perm_c, dtype=np.int64),
        lu=lu,
        yf=sp.csr_matrix(ppci["Yf"]),
        yt=sp.csr_matrix(ppci["Yt"]),
        f_bus=f_bus,
        t_bus=t_bus,
        branch_is=branch_is,
        base_kv=bus[:, _BUS_BASE_KV].astype(float),
        bus_ppci=bus_ppci,
        line_range=branch_lookup.get("line"),
        trafo_range=branch_lookup.get("trafo"),
        elem_bus=elem_bus,
        elem_scaling=elem_scaling,
        s_other=s_other,
        pos_in_pq=pos_in_pq,
    )


def sensitivity(model: NetworkModel, pos: np.ndarray) -> np.ndarray:
    """``Im(Z[pos, pos])`` with ``Z = Ypp^-1``: d|V_i|/dq_j at |V| = 1 [pu/pu]."""
    n_pq = len(model.pq)
    if len(pos) == 0:
        return np.zeros((0, 0))
    e = np.zeros((n_pq, len(pos)), dtype=complex)
    e[pos, np.arange(len(pos))] = 1.0
    z = model.lu.solve(e)
    return np.ascontiguousarray(z[pos, :].imag)


def _split_factors(lu_l: sp.csc_matrix, lu_u: sp.csc_matrix):
    """Strict triangles of the LU factors (CSC) and the inverse diagonal of U, for the kernel."""
    n = lu_l.shape[0]
    lo = sp.tril(lu_l, k=-1, format="csc")
    up = sp.triu(lu_u, k=1, format="csc")
    lo.sort_indices()
    up.sort_indices()
    d = lu_u.diagonal()
    if np.any(d == 0):
        raise ConfigError("singular admittance matrix: is a part of the grid without a slack?")
    return (
        lo.indptr.astype(np.int64),
        lo.indices.astype(np.int64),
        lo.data.astype(np.complex128),
        up.indptr.astype(np.int64),
        up.indices.astype(np.int64),
        up.data.astype(np.complex128),
        (1.0 / d).astype(np.complex128),
        n,
    )


@njit(inline="always")
def _lu_solve(b, x, y, l_ptr, l_idx, l_val, u_ptr, u_idx, u_val, u_dinv, perm_r, perm_c):
    """x = A^-1 b with Pr A Pc = L U (strict CSC triangles, L unit diagonal, 1/diag(U))."""
    n = b.shape[0]
    for i in range(n):
        y[perm_r[i]] = b[i]
    for j in range(n):  # forward: L y = y
        yj = y[j]
        for k in range(l_ptr[j], l_ptr[j + 1]):
            y[l_idx[k]] -= l_val[k] * yj
    for j in range(n - 1, -1, -1):  # backward: U z = y
        yj = y[j] * u_dinv[j]
        y[j] = yj
        for k in range(u_ptr[j], u_ptr[j + 1]):
            y[u_idx[k]] -= u_val[k] * yj
    for i in range(n):
        x[i] = y[perm_c[i]]


@njit(inline="always")
def _qv_point(vm, qm, cap, v1, v2, v3, v4):
    """Q(V) characteristic at ``vm`` clipped to the capability limit ``cap`` [pu]."""
    if vm <= v1:
        fc = qm
    elif vm < v2:
        fc = qm * (v2 - vm) / (v2 - v1)
    elif vm <= v3:
        fc = 0.0
    elif vm < v4:
        fc = -qm * (vm - v3) / (v4 - v3)
    else:
        fc = -qm
    if fc > cap:
        return cap
    if fc < -cap:
        return -cap
    return fc


#: sweeps of :func:`solve_qv_model` after which the model is solved directly on the sections found
_QV_DIRECT_ATTEMPTS = 4


@njit(inline="always")
def _qv_sweep(a_off, kmat, vmag, q, p, q_max, q_cap, v1, v2, v3, v4, pattern):
    """One Gauss-Seidel sweep of :func:`solve_qv_model`; returns the largest change of q.

    ``p = q / vmag`` is kept up to date; ``pattern[c]`` records the section each inverter's new q
    lies on: 0 zero (dead band or no capability), 1 low droop, 2 high droop, 3 at +limit, 4 at
    -limit.
    """
    n_c = q.shape[0]
    change = 0.0
    for c in range(n_c):
        b = a_off[c]
        for j in range(n_c):
            if j != c:
                b += kmat[c, j] * p[j]
        k = kmat[c, c] / vmag[c]
        qm = q_max[c]
        lim = min(qm, q_cap[c])
        section = 0
        if lim <= 0.0:
            new = 0.0
        elif b < v2:  # raise the voltage: q on the low droop, q >= 0
            new = qm * (v2 - b) / ((v2 - v1) + k * qm)
            section = 1
            if new > lim:
                new = lim
                section = 3
        elif b > v3:  # lower the voltage: q on the high droop, q <= 0
            new = -qm * (b - v3) / ((v4 - v3) + k * qm)
            section = 2
            if new < -lim:
                new = -lim
                section = 4
        else:
            new = 0.0
        pattern[c] = section
        d = abs(new - q[c])
        if d > change:
            change = d
        q[c] = new
        p[c] = new / vmag[c]
    return change


@njit()
def _qv_direct(a_off, kmat, vmag, q, p, q_max, v1, v2, v3, v4, pattern, idx, mat, rhs):
    """Solve the Q(V) model exactly for the inverters on a droop, the others held where they are.

    On the droops the model is linear: ``q_c (v2 - v1) / q_max_c + sum_j K_cj q_j / |V_j| =
    v2 - a_c`` (low droop; ``v4 - v3`` and ``v3`` on the high droop), a symmetric positive definite
    system in ``p = q / |V|``. Returns False (and leaves ``q`` alone) when it is singular.
    """
    n_c = q.shape[0]
    n_f = 0
    for c in range(n_c):
        if pattern[c] == 1 or pattern[c] == 2:
            idx[n_f] = c
            n_f += 1
    if n_f == 0:
        return False
    for ii in range(n_f):
        c = idx[ii]
        if pattern[c] == 1:
            r = v2 - a_off[c]
            slope = v2 - v1
        else:
            r = v3 - a_off[c]
            slope = v4 - v3
        for j in range(n_c):
            if pattern[j] != 1 and pattern[j] != 2:
                r -= kmat[c, j] * p[j]
        rhs[ii] = r
        for jj in range(n_f):
            mat[ii, jj] = kmat[c, idx[jj]]
        mat[ii, ii] += vmag[c] * slope / q_max[c]
    # Gaussian elimination with partial pivoting
    for col in range(n_f):
        piv = col
        best = abs(mat[col, col])
        for row in range(col + 1, n_f):
            if abs(mat[row, col]) > best:
                best = abs(mat[row, col])
                piv = row
        if not best > 0.0:
            return False
        if piv != col:
            for jj in range(col, n_f):
                tmp = mat[col, jj]
                mat[col, jj] = mat[piv, jj]
                mat[piv, jj] = tmp
            tmp = rhs[col]
            rhs[col] = rhs[piv]
            rhs[piv] = tmp
        inv = 1.0 / mat[col, col]
        for row in range(col + 1, n_f):
            fac = mat[row, col] * inv
            if fac != 0.0:
                for jj in range(col + 1, n_f):
                    mat[row, jj] -= fac * mat[col, jj]
                rhs[row] -= fac * rhs[col]
    for ii in range(n_f - 1, -1, -1):
        acc = rhs[ii]
        for jj in range(ii + 1, n_f):
            acc -= mat[ii, jj] * rhs[jj]
        rhs[ii] = acc / mat[ii, ii]
    for ii in range(n_f):
        if not np.isfinite(rhs[ii]):
            return False
    for ii in range(n_f):
        c = idx[ii]
        p[c] = rhs[ii]
        q[c] = rhs[ii] * vmag[c]
    return True


@njit()
def _solve_qv_work(
    a_off,
    kmat,
    vmag,
    q,
    q_max,
    q_cap,
    v1,
    v2,
    v3,
    v4,
    tol,
    max_sweeps,
    p,
    pattern,
    idx,
    mat,
    rhs,
):
    """:func:`solve_qv_model` with its work arrays given (the kernel allocates them once)."""
    n_c = q.shape[0]
    for c in range(n_c):
        p[c] = q[c] / vmag[c]
    for sweep in range(max_sweeps):
        change = _qv_sweep(a_off, kmat, vmag, q, p, q_max, q_cap, v1, v2, v3, v4, pattern)
        if change <= tol:
            return sweep + 1
        if sweep < _QV_DIRECT_ATTEMPTS:
            _qv_direct(a_off, kmat, vmag, q, p, q_max, v1, v2, v3, v4, pattern, idx, mat, rhs)
    return max_sweeps


@njit()
def solve_qv_model(a_off, kmat, vmag, q, q_max, q_cap, v1, v2, v3, v4, tol, max_sweeps):
    """Solve ``q_c = f_c(a_c + sum_j kmat[c, j] q_j / vmag[j])`` for all c, in place in ``q``.

    The linear voltage model of the Q(V) inverters: ``a`` the voltage each inverter sees at
    ``q = 0``, ``kmat`` [pu/pu] the sensitivity ``d|V_c| / dq_j`` at ``|V_j| = 1``. With ``kmat``
    symmetric positive semi-definite and every ``f_c`` non-increasing, the solution is the unique
    minimiser of a strictly convex function (``1/2 p'Kp + a'p`` plus one convex piecewise-quadratic
    term per inverter, ``p = q / |V|``), so the solution exists for every curve, ``q_max`` and
    capability limit. It is found by exact coordinate minimisation (nonlinear Gauss-Seidel: each
    inverter solves its own piecewise-linear curve given the others), which converges for such
    problems whatever the slopes; ``q`` on entry is the warm start. Gauss-Seidel converges only
    linearly where the inverters are strongly coupled (tens of sweeps on a long feeder), so after
    each of the first sweeps that has not converged, the model is solved directly on the sections
    of the curves that sweep found (a linear system, exact when the sections are right), and the
    sweeps go on from there: they confirm that solution (a sweep that changes no q by more than
    ``tol``, the same stopping rule) or correct the sections, and after
    :data:`_QV_DIRECT_ATTEMPTS` direct solves plain Gauss-Seidel takes over. Returns the number of
    sweeps.
    """
    n_c = q.shape[0]
    return _solve_qv_work(
        a_off,
        kmat,
        vmag,
        q,
        q_max,
        q_cap,
        v1,
        v2,
        v3,
        v4,
        tol,
        max_sweeps,
        np.empty(n_c),
        np.empty(n_c, dtype=np.int64),
        np.empty(n_c, dtype=np.int64),
        np.empty((n_c, n_c)),
        np.empty(n_c),
    )


@njit()
def _solve_block(
    s_base,  # (T, n_pq) complex, constant injections [pu]
    w,  # (n_pq,)
    y_ptr,
    y_idx,
    y_val,  # Ypp CSR
    l_ptr,
    l_idx,
    l_val,
    u_ptr,
    u_idx,
    u_val,
    u_dinv,
    perm_r,
    perm_c,
    ctrl_pos,  # (n_c,) position in pq of each Q(V) inverter
    q_max,  # (T, n_c) Q(V) saturation [pu]
    q_cap,  # (T, n_c) capability limit, eq. (3) [pu]
    vm_err,  # (T, n_c) measurement error [pu]
    kmat,  # (n_c, n_c) sensitivity Im(Z)
    v1,
    v2,
    v3,
    v4,
    tol,
    max_iter,
    v_out,  # (T, n_pq) complex
    q_out,  # (T, n_c)
    it_out,  # (T,) int
    t0,  # first step of this block
    t1,  # end of this block (exclusive)
):
    n_steps, n_pq = s_base.shape
    n_c = ctrl_pos.shape[0]
    v = np.empty(n_pq, dtype=np.complex128)
    s = np.empty(n_pq, dtype=np.complex128)
    cur = np.empty(n_pq, dtype=np.complex128)
    dv = np.empty(n_pq, dtype=np.complex128)
    tmp = np.empty(n_pq, dtype=np.complex128)
    q = np.empty(n_c)
    f = np.empty(n_c)
    vmag = np.empty(n_c)
    a_off = np.empty(n_c)
    qv_p = np.empty(n_c)
    qv_pattern = np.empty(n_c, dtype=np.int64)
    qv_idx = np.empty(n_c, dtype=np.int64)
    qv_mat = np.empty((n_c, n_c))
    qv_rhs = np.empty(n_c)
    for t in range(t0, t1):
        for i in range(n_pq):
            v[i] = w[i]
        # initial q: characteristic at the no-load voltage
        for c in range(n_c):
            q[c] = 0.0
        converged = False
        it = 0
        while it <= max_iter:
            # f: characteristic at the present voltage (after iteration 0 it was evaluated at
            # this voltage by the q update below and is reused)
            if it == 0:
                for c in range(n_c):
                    vm = abs(v[ctrl_pos[c]]) + vm_err[t, c]
                    f[c] = _qv_point(vm, q_max[t, c], q_cap[t, c], v1, v2, v3, v4)
                    q[c] = f[c]
            # injections with the present q
            for i in range(n_pq):
                s[i] = s_base[t, i]
            for c in range(n_c):
                s[ctrl_pos[c]] += 1j * q[c]
            # mismatch: V conj(Ypp (V - w)) - S
            for i in range(n_pq):
                dv[i] = v[i] - w[i]
            mis2 = 0.0  # largest squared mismatch
            for i in range(n_pq):
                acc = 0.0 + 0.0j
                for k in range(y_ptr[i], y_ptr[i + 1]):
                    acc += y_val[k] * dv[y_idx[k]]
                d = v[i] * np.conj(acc) - s[i]
                m2 = d.real * d.real + d.imag * d.imag
                if m2 > mis2:
                    mis2 = m2
            qres = 0.0
            for c in range(n_c):
                r = abs(f[c] - q[c])
                if r > qres:
                    qres = r
            if mis2 < tol * tol and qres < tol:
                converged = True
                break
            if it == max_iter:
                break
            it += 1
            # voltage update (Z-bus)
            for i in range(n_pq):
                cur[i] = np.conj(s[i] / v[i])
            _lu_solve(
                cur, dv, tmp, l_ptr, l_idx, l_val, u_ptr, u_idx, u_val, u_dinv, perm_r, perm_c
            )
            for i in range(n_pq):
                v[i] = w[i] + dv[i]
            # q update: solve the piecewise-linear model q = f(|V| + K'(q_new - q)) exactly
            if n_c > 0:
                for c in range(n_c):
                    vmag[c] = abs(v[ctrl_pos[c]])
                    vm = vmag[c] + vm_err[t, c]
                    f[c] = _qv_point(vm, q_max[t, c], q_cap[t, c], v1, v2, v3, v4)
                for j in range(n_c):
                    qv_p[j] = q[j] / vmag[j]
                for c in range(n_c):
                    acc2 = vmag[c] + vm_err[t, c]
                    for j in range(n_c):
                        acc2 -= kmat[c, j] * qv_p[j]
                    a_off[c] = acc2
                _solve_qv_work(
                    a_off,
                    kmat,
                    vmag,
                    q,
                    q_max[t],
                    q_cap[t],
                    v1,
                    v2,
                    v3,
                    v4,
                    tol * 1e-3,
                    1000,
                    qv_p,
                    qv_pattern,
                    qv_idx,
                    qv_mat,
                    qv_rhs,
                )
        for i in range(n_pq):
            v_out[t, i] = v[i]
        for c in range(n_c):
            q_out[t, c] = q[c]
        it_out[t] = it if converged else -1


# Threads pay off only for long horizons (starting them costs milliseconds on a busy machine, a
# 15-bus step costs microseconds): short horizons call the block solver directly.
@njit(parallel=True)
def _solve_parallel(
    s_base,
    w,
    y_ptr,
    y_idx,
    y_val,
    l_ptr,
    l_idx,
    l_val,
    u_ptr,
    u_idx,
    u_val,
    u_dinv,
    perm_r,
    perm_c,
    ctrl_pos,
    q_max,
    q_cap,
    vm_err,
    kmat,
    v1,
    v2,
    v3,
    v4,
    tol,
    max_iter,
    v_out,
    q_out,
    it_out,
    n_blocks,
):
    n_steps = s_base.shape[0]
    block = (n_steps + n_blocks - 1) // n_blocks
    for bi in numba.prange(n_blocks):
        t0 = bi * block
        t1 = min(n_steps, t0 + block)
        if t0 < t1:
            _solve_block(
                s_base,
                w,
                y_ptr,
                y_idx,
                y_val,
                l_ptr,
                l_idx,
                l_val,
                u_ptr,
                u_idx,
                u_val,
                u_dinv,
                perm_r,
                perm_c,
                ctrl_pos,
                q_max,
                q_cap,
                vm_err,
                kmat,
                v1,
                v2,
                v3,
                v4,
                tol,
                max_iter,
                v_out,
                q_out,
                it_out,
                t0,
                t1,
            )


_PARALLEL_MIN_STEPS = 4096


def solve_steps(
    model: NetworkModel,
    s_base: np.ndarray,
    *,
    ctrl_pos: np.ndarray,
    q_max: np.ndarray,
    q_cap: np.ndarray,
    vm_err: np.ndarray,
    kmat: np.ndarray,
    qv_points: tuple[float, float, float, float],
    tol: float,
    max_iter: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve all steps of ``s_base`` (T, n_pq) [pu]; returns V (T, n_pq), q (T, n_c), iterations.

    ``iterations[t] == -1`` marks a step that did not converge within ``max_iter``.
    """
    n_steps = s_base.shape[0]
    n_pq = len(model.pq)
    n_c = len(ctrl_pos)
    v_out = np.empty((n_steps, n_pq), dtype=np.complex128)
    q_out = np.empty((n_steps, n_c))
    it_out = np.empty(n_steps, dtype=np.int64)
    if n_steps == 0:
        return v_out, q_out, it_out
    y = model.ypp
    l_ptr, l_idx, l_val, u_ptr, u_idx, u_val, u_dinv, _ = _split_factors(model.lu_l, model.lu_u)
    n_blocks = max(1, min(n_steps, 8 * numba.get_num_threads()))
    v1, v2, v3, v4 = (float(x) for x in qv_points)
    args = (
        np.ascontiguousarray(s_base, dtype=np.complex128),
        model.w.astype(np.complex128),
        y.indptr.astype(np.int64),
        y.indices.astype(np.int64),
        y.data.astype(np.complex128),
        l_ptr,
        l_idx,
        l_val,
        u_ptr,
        u_idx,
        u_val,
        u_dinv,
        model.perm_r,
        model.perm_c,
        np.ascontiguousarray(ctrl_pos, dtype=np.int64),
        np.ascontiguousarray(q_max, dtype=float).reshape(n_steps, n_c),
        np.ascontiguousarray(q_cap, dtype=float).reshape(n_steps, n_c),
        np.ascontiguousarray(vm_err, dtype=float).reshape(n_steps, n_c),
        np.ascontiguousarray(kmat, dtype=float).reshape(n_c, n_c),
        v1,
        v2,
        v3,
        v4,
        float(tol),
        int(max_iter),
        v_out,
        q_out,
        it_out,
    )
    if n_steps >= _PARALLEL_MIN_STEPS and numba.get_num_threads() > 1:
        _solve_parallel(*args, n_blocks)
    else:
        _solve_block(*args, 0, n_steps)
    return v_out, q_out, it_out


def branch_results(model: NetworkModel, v_full: np.ndarray) -> dict[str, np.ndarray]:
    """Branch flows as pandapower computes them, for all ppc branches.

    Parameters
    ----------
    v_full : numpy.ndarray
        (T, n_bus) complex bus voltages in ppci order [pu].

    Returns
    -------
    dict
        ``s_from``, ``s_to`` (T, n_branch_ppc) complex [MVA], ``i_from_ka``, ``i_to_ka`` (T,
        n_branch_ppc) [kA]; zero for out-of-service branches, as in pandapower.
    """
    n_steps = v_full.shape[0]
    n_br = len(model.branch_is)
    i_f = (model.yf @ v_full.T).T
    i_t = (model.yt @ v_full.T).T
    s_f_is = v_full[:, model.f_bus] * np.conj(i_f) * model.base_mva
    s_t_is = v_full[:, model.t_bus] * np.conj(i_t) * model.base_mva
    vm_f = np.abs(v_full[:, model.f_bus]) * model.base_kv[model.f_bus]
    vm_t = np.abs(v_full[:, model.t_bus]) * model.base_kv[model.t_bus]
    s_from = np.zeros((n_steps, n_br), dtype=complex)
    s_to = np.zeros((n_steps, n_br), dtype=complex)
    i_from = np.zeros((n_steps, n_br))
    i_to = np.zeros((n_steps, n_br))
    s_from[:, model.branch_is] = s_f_is
    s_to[:, model.branch_is] = s_t_is
    i_from[:, model.branch_is] = np.abs(s_f_is) / vm_f / np.sqrt(3)
    i_to[:, model.branch_is] = np.abs(s_t_is) / vm_t / np.sqrt(3)
    return {"s_from": s_from, "s_to": s_to, "i_from_ka": i_from, "i_to_ka": i_to}

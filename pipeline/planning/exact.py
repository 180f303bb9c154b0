"""The paper's MILP (eqs. 1-10) solved exactly.

Two formulations of the same problem:

* ``formulation="flow"`` (default): the aggregated fleet flow of
  :mod:`pipeline.planning.flow_model` with integral arc flows.  Identical UAVs at a site aggregate
  exactly and any integral flow decomposes into D flight paths, so its optimum is the
  paper's optimum; it is far smaller and has no UAV symmetry.
* ``formulation="paper"``: the paper-literal model with per-UAV binaries γ, τ, ρ and
  per-UAV shares φ (eqs. 1-10 as written, the contract's start convention as a virtual
  recharge at step −1 at the UAV's start site), built with cvxpy
  (:func:`paper_literal_model`).  Meant for tiny instances, to show both agree.

Either way the flights are then fixed and the spectrum re-allocated by
:func:`~pipeline.planning.allocation.allocate_spectrum` (max-min, then total), or by the
build's objective.  With the ``leximin`` objective and the flow formulation the MILP is
not eq. (10) alone: the leximin vector over flights and shares is maximised exactly,
level by level (:mod:`pipeline.planning.leximin_milp`; small instances).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from pipeline.errors import InstanceError, SolverError
from pipeline.planning import highs
from pipeline.planning.allocation import AllocationResult, allocate_spectrum
from pipeline.planning.flow_model import build_model
from pipeline.planning.instance import COVER, RECHARGE, TRAVEL, Instance, Plan, window_counts
from pipeline.planning.network import decompose_flow
from pipeline.planning.result import PlanResult, relative_gap  # re-exported: planners import them from here
from pipeline.planning.start import start_sites

#: the share of ``time_limit_s`` the MILP may use; the allocation stage has the rest
MILP_SHARE = 0.85


def _left(time_limit_s: float, t0: float) -> float:
    """The seconds of ``time_limit_s`` left since ``t0`` (at least 1: the allocation
    stage falls back to an equal split when its LP does not finish)."""
    return max(time_limit_s - (time.perf_counter() - t0), 1.0)


def final_allocation(
    instance: Instance, plan: Plan, objective: Any = None, *, time_limit_s: float | None = None,
    start: Any = None,
) -> AllocationResult:
    """The allocation stage every strategy ends with, on the flights of ``plan``.

    ``objective`` is the build's objective (:class:`~pipeline.planning.objectives.Objective`):
    :func:`~pipeline.planning.objectives.allocate` runs for it; ``objective=None`` keeps
    the paper's lexicographic allocation
    :func:`~pipeline.planning.allocation.allocate_spectrum` (eq. 10, then fair totals,
    then total throughput).  Never raises for lack of time: with a ``time_limit_s`` that
    the paper's LP does not meet, the capacity is split equally (as ``objectives.allocate``
    does for every objective), so minutes of planning are never lost to the last LP.
    ``start`` (:class:`~pipeline.planning.allocation_lp.LpStart`): an optimum of these
    flights' eq. (10) LP that a planner solved already; the leximin levels start from it."""
    if objective is not None:
        from pipeline.planning import objectives

        return objectives.allocate(instance, plan, objective, time_limit_s=time_limit_s, start=start)
    if time_limit_s is None:
        return allocate_spectrum(instance, plan)
    from pipeline.planning import objectives

    return objectives.allocate(instance, plan, objectives.Objective("paper"), time_limit_s=time_limit_s)


def plan_exact(
    instance: Instance,
    *,
    objective: Any = None,
    time_limit_s: float = 60,
    mip_gap: float = 1e-6,
    formulation: str = "flow",
    verbose: bool = False,
) -> PlanResult:
    """Solve the MILP; returns a :class:`PlanResult` (raises :class:`SolverError` if the
    solver ends without any feasible plan)."""
    if formulation not in ("flow", "paper"):
        raise InstanceError(f"formulation={formulation!r}; expected 'flow' or 'paper'", field="formulation")
    t0 = time.perf_counter()
    limit_total = time_limit_s
    time_limit_s = MILP_SHARE * time_limit_s  # the rest is the allocation's (it ran unbounded after the MILP)
    # leximin over no servable pair is the empty vector: every plan is optimal, and the
    # ordered MILPs have no level to solve (they end with no plan): the eq.-(10) MILP below
    # (t = 0) gives a plan and its bound 0
    if formulation == "flow" and getattr(objective, "name", None) == "leximin" and instance.servable().any():
        return _plan_exact_leximin(instance, objective, time_limit_s=limit_total, mip_gap=mip_gap, t0=t0)
    if formulation == "paper":
        plan, status, ub, secs, size = _solve_paper(
            instance, time_limit_s=time_limit_s, mip_gap=mip_gap, verbose=verbose
        )
        report = {"method": "exact-paper-cvxpy", "size": size, "milp_seconds": secs}
    else:
        model = build_model(instance, integral=True)
        build_s = time.perf_counter() - t0
        r = highs.solve(
            model.c, model.A, model.row_lo, model.row_hi, model.col_lo, model.col_hi,
            integrality=model.integrality, time_limit_s=time_limit_s, mip_gap=mip_gap, verbose=verbose,
        )
        if r.x is None:
            raise SolverError(f"MILP ended without a feasible plan: {r.status}", field="exact")
        arcs = model.block(r.x, "arc")
        assert model.network is not None  # a flight model always has its network
        plan = decompose_flow(model.network, arcs, instance.drones)
        status, ub, secs = r.status, r.dual_bound, r.solve_seconds
        report = {
            "method": "exact-flow-milp",
            "size": model.size,
            "build_seconds": build_s,
            "milp_seconds": secs,
            "milp_objective": r.objective,
            "mip_gap": r.gap,
        }
    alloc = final_allocation(instance, plan, objective, time_limit_s=_left(limit_total, t0))
    value = alloc.objective
    ub = max(float(ub), value)  # the dual bound is never below a feasible value
    gap = relative_gap(value, ub)
    return PlanResult(
        plan=plan,
        allocation=alloc.allocation,
        objective=value,
        upper_bound=ub,
        gap=gap,
        solve_seconds=time.perf_counter() - t0,
        status=status,
        proven_optimal=(status == "Optimal" and gap <= max(mip_gap, 1e-6) * 10),
        total_throughput_mbps=alloc.total_throughput_mbps,
        report=report,
    )


def _plan_exact_leximin(instance: Instance, objective: Any, *, time_limit_s: float, mip_gap: float,
                        t0: float) -> PlanResult:
    """The leximin-optimal plan over flights and shares, by ordered-sum MILPs per level
    (:func:`~pipeline.planning.leximin_milp.ordered_leximin`, ``mip_gap`` at most 1e-9:
    levels closer than that are one level); its flights then get the leximin allocation.

    ``levels`` are the MILP levels (value, dual bound given the earlier levels, pairs);
    ``upper_bound`` is level 1's dual bound, a bound on eq. (10) over all plans."""
    from pipeline.planning.leximin_milp import ordered_leximin

    run = ordered_leximin(instance, time_limit_s=MILP_SHARE * time_limit_s, mip_gap=min(mip_gap, 1e-9))
    if run.x is None:
        raise SolverError(f"leximin MILP ended without a feasible plan: {run.status}", field="exact")
    assert run.model.network is not None
    plan = decompose_flow(run.model.network, run.model.block(run.x, "arc"), instance.drones)
    alloc = final_allocation(instance, plan, objective, time_limit_s=_left(time_limit_s, t0))
    value = alloc.objective
    ub = max(float(run.levels[0]["bound"]), value) if run.levels else float("nan")
    reason = "" if run.levels else f"the time limit ended before leximin level 1 was certified ({run.status})"
    gap = relative_gap(value, ub)
    status = "Optimal" if run.complete else f"levels: {run.status}"
    return PlanResult(
        plan=plan, allocation=alloc.allocation, objective=value, upper_bound=ub, gap=gap,
        solve_seconds=time.perf_counter() - t0, status=status,
        proven_optimal=run.complete and gap <= 1e-6, total_throughput_mbps=alloc.total_throughput_mbps,
        report={"method": "exact-leximin-ordered-milp", "size": run.model.size, "milps": run.milps,
                "milp_seconds": run.seconds},
        levels=run.levels, objective_name="leximin", objective_value=value, bound_reason=reason,
    )


# ---------------------------------------------------------------------------------------
# the paper-literal per-UAV model (cvxpy)
# ---------------------------------------------------------------------------------------
def paper_literal_model(instance: Instance):
    """The paper's MILP, eqs. (1)-(10), per UAV, as a ``cvxpy.Problem``.

    Returns ``(problem, variables)`` where ``variables`` holds lists (one per UAV) of
    ``gamma`` (K, Z), ``tau`` (K, L), ``rho`` (K, |R|), ``start`` (|R|,) (the virtual
    recharge at step −1 that puts the UAV at its site with a full battery, fixed by
    :func:`pipeline.planning.start.start_sites` as for every strategy) and ``phi``
    (K, P) over the P pairs (a,z) with T > 0, plus ``t``.  The min of eq. (10) runs over
    the servable pairs with the contract's window mean (9).
    """
    import cvxpy as cp

    A_, K, Z = instance.n_areas, instance.steps, instance.n_zones
    D, B, H = instance.drones, instance.battery_steps, instance.window_steps
    T, N = instance.T_mbps, instance.N
    Lk = instance.links.astype(np.int64)
    nL = len(Lk)
    R = instance.recharge_zones.astype(np.int64)
    nR = len(R)
    pa, pz = np.nonzero(T > 0)
    P = len(pa)
    # incidence matrices
    inc_to = sp.csr_matrix((np.ones(nL), (np.arange(nL), Lk[:, 1])), shape=(nL, Z))  # τ → arrival zone
    r_to_z = sp.csr_matrix((np.ones(nR), (np.arange(nR), R)), shape=(nR, Z))
    p_to_z = sp.csr_matrix((np.ones(P), (np.arange(P), pz)), shape=(P, Z))
    p_to_a = sp.csr_matrix((T[pa, pz], (np.arange(P), pa)), shape=(P, A_))

    gamma = [cp.Variable((K, Z), boolean=True, name=f"gamma{d}") for d in range(D)]
    tau = [cp.Variable((K, nL), boolean=True, name=f"tau{d}") for d in range(D)] if nL else [None] * D
    rho = [cp.Variable((K, nR), boolean=True, name=f"rho{d}") for d in range(D)]
    start = [cp.Variable(nR, boolean=True, name=f"start{d}") for d in range(D)]
    first_site = start_sites(instance)
    phi = [cp.Variable((K, max(P, 1)), nonneg=True, name=f"phi{d}") for d in range(D)]
    t = cp.Variable(name="t")
    cons = []
    for d in range(D):
        g, r, s0, f = gamma[d], rho[d], start[d], phi[d]
        tv = tau[d]
        acts = cp.sum(g, axis=1) + cp.sum(r, axis=1) + (cp.sum(tv, axis=1) if nL else 0)
        site = np.zeros(nR)
        site[int(np.flatnonzero(R == first_site[d])[0])] = 1.0
        cons += [acts == 1, s0 == site]  # eq. (1); UAV d starts at its site (contract)
        # presence at the end of step k−1 at zone z (k = 0: the virtual recharge)
        arrive = g + r @ r_to_z + (tv @ inc_to if nL else 0)  # (K, Z), end of step k
        prev = cp.vstack([cp.reshape(s0 @ r_to_z, (1, Z), order="C"), arrive[:-1, :]]) if K > 1 else cp.reshape(
            s0 @ r_to_z, (1, Z), order="C"
        )
        cons.append(g <= prev)  # eq. (2)
        cons.append(r <= prev[:, R])  # eq. (3)
        if nL:
            cons.append(tv <= prev[:, Lk[:, 0]])  # eq. (4)
        # eq. (5): a recharge among steps k−B..k (step −1 = the start) for every k ≥ B
        rs = cp.sum(r, axis=1)
        for k in range(B, K):
            cons.append(cp.sum(rs[k - B : k + 1]) >= 1)
        # eq. (6): Σ_a φ(a,d,k,z) ≤ γ(d,k,z)
        if P:
            cons.append(f @ p_to_z <= g)
    if P:
        cons.append(sum(phi[d] for d in range(D)) @ p_to_z <= 1)  # eq. (7)
        thr = sum(phi[d] for d in range(D)) @ p_to_a  # (K, A): Σ_z T Σ_d φ
    srv = instance.servable()
    srv_a, srv_k = np.nonzero(srv)
    if len(srv_a) and P:
        invN = np.divide(1.0, N, out=np.zeros_like(N), where=N > 0).T  # (K, A)
        mu = cp.multiply(thr, invN)  # eq. (8)
        mu_vec = cp.reshape(mu, (K * A_,), order="C")  # index k*A + a
        # eq. (9) with the contract's mean over the window's steps with N > 0
        row_parts, col_parts = [], []
        n = window_counts(N, H)[srv_a, srv_k].astype(float)
        for j in range(H):
            h = srv_k - j
            ok = h >= 0
            ok[ok] = N[srv_a[ok], h[ok]] > 0
            row_parts.append(np.flatnonzero(ok))
            col_parts.append(h[ok] * A_ + srv_a[ok])
        rows = np.concatenate(row_parts)
        cols = np.concatenate(col_parts)
        vals = 1.0 / n[rows]
        W = sp.csr_matrix((vals, (rows, cols)), shape=(len(srv_a), K * A_))
        cons.append(W @ mu_vec >= t)  # eq. (10): t = min μ̄
        objective = cp.Maximize(t)
    else:
        cons.append(t == 0)
        objective = cp.Maximize(t)
    prob = cp.Problem(objective, cons)
    variables = {"gamma": gamma, "tau": tau, "rho": rho, "start": start, "phi": phi, "t": t}
    return prob, variables


def _solve_paper(instance: Instance, *, time_limit_s: float, mip_gap: float, verbose: bool):
    import cvxpy as cp

    prob, v = paper_literal_model(instance)
    t0 = time.perf_counter()
    prob.solve(solver=cp.HIGHS, verbose=verbose, time_limit=float(time_limit_s), mip_rel_gap=float(mip_gap))
    secs = time.perf_counter() - t0
    if v["gamma"][0].value is None:
        raise SolverError(f"paper-literal MILP ended without a feasible plan: {prob.status}", field="exact")
    plan = plan_from_binaries(instance, v)
    status = "Optimal" if prob.status == cp.OPTIMAL else str(prob.status)
    ub = float(prob.value) if prob.status == cp.OPTIMAL else float("inf")
    size = {
        "variables": int(sum(x.size for x in prob.variables())),
        "constraints": int(sum(c.size for c in prob.constraints)),
    }
    return plan, status, ub, secs, size


def plan_from_binaries(instance: Instance, v: dict) -> Plan:
    """A :class:`Plan` from the per-UAV binaries of :func:`paper_literal_model`."""
    D, K, B = instance.drones, instance.steps, instance.battery_steps
    R = instance.recharge_zones
    Lk = instance.links
    action = np.zeros((D, K), dtype=np.int8)
    zone = np.zeros((D, K), dtype=np.int64)
    to_zone = np.zeros((D, K), dtype=np.int64)
    battery = np.zeros((D, K), dtype=np.int64)
    for d in range(D):
        g = np.rint(v["gamma"][d].value)
        r = np.rint(v["rho"][d].value)
        tv = np.rint(v["tau"][d].value) if v["tau"][d] is not None else np.zeros((K, 0))
        b = B
        for k in range(K):
            if g[k].max(initial=0) > 0.5:
                z = int(np.argmax(g[k]))
                action[d, k], zone[d, k], to_zone[d, k] = COVER, z, z
                b -= 1
            elif r[k].max(initial=0) > 0.5:
                z = int(R[np.argmax(r[k])])
                action[d, k], zone[d, k], to_zone[d, k] = RECHARGE, z, z
                b = B
            else:
                li = int(np.argmax(tv[k]))
                action[d, k], zone[d, k], to_zone[d, k] = TRAVEL, int(Lk[li, 0]), int(Lk[li, 1])
                b -= 1
            battery[d, k] = b
    return Plan(action=action, zone=zone, to_zone=to_zone, battery_after=battery)

"""The paper's relaxation-based strategy: LP relaxation, then a feasible integral plan.

1. Solve the LP relaxation of the fleet-flow model (γ, τ, ρ ∈ [0,1], i.e. fractional
   arc flows; :mod:`pipeline.planning.flow_model`).  Its value bounds the optimum; the
   bound we report is the smaller of the LP objective (when HiGHS proves it optimal) and
   the Lagrangian bound U(α, w) evaluated at the LP's duals, which is valid for any
   multipliers, so solver tolerances cannot make it invalid.
2. Turn it into an integral plan, feasible by construction:

   * ``rounding="flow"`` (default): an integral D-unit flow over the same
     (zone, battery) graph maximising Σ x*_arc·x_arc with capacity ⌈x*_arc⌉ on the
     LP's support (integral by total unimodularity: a vertex of a network LP), then
     decomposed into D flight paths;
   * ``rounding="paper"``: the paper's literal rule ("for every time step, perform the
     action associated with the highest relaxed variable") on per-UAV relaxed values
     (the fractional flow decomposed into weighted paths dealt to the D UAVs), with a
     repair step: when the chosen action starts elsewhere (a *teleport*) or would break
     the battery (a *battery violation*), the UAV instead takes its highest-valued
     action among those its state allows in the pruned network (which keeps a site in
     reach).  Both counts are reported.
3. With flights fixed, :func:`~pipeline.planning.allocation.allocate_spectrum`.

Which relaxation (``model=``): ``"auto"`` (default) solves the full LP above when it is
small (:func:`choose_model`: ≤ 150k flight arcs and share columns; then a flow MILP
polish if the certified gap exceeds ``gap_target``), and otherwise the Lagrangian-dual
planner :func:`~pipeline.planning.lagrangian.plan_dual` (``"dual"``): bounds from the
LP relaxations of the first K' steps / of windows around the bottleneck (each a
provable relaxation of the whole problem, certified by U(α, w) at its duals), flights
from per-UAV longest paths priced by those duals.  Measured on the 500-area, 100-zone,
20-UAV, 150-step instances (docs/benchmarks.md, "Planner"): 7 s on the default city,
100-170 s on the seeded random ones, gap < 1e-6.  ``"full"`` and ``"pooled"`` stay
selectable.
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.errors import InstanceError, SolverError
from pipeline.planning import highs
from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.exact import PlanResult, relative_gap
from pipeline.planning.flow_model import build_model, build_pooled_model, dual_multipliers
from pipeline.planning.instance import COVER, Instance, Plan
from pipeline.planning.lagrangian import lagrangian_bound, plan_dual, window_weights
from pipeline.planning.network import FlightNetwork, best_path, build_network, decompose_flow, network_rows

METHODS = ("choose", "simplex", "ipm", "pdlp")


def improve_plan(
    instance: Instance,
    net: FlightNetwork,
    plan: Plan,
    alloc,
    *,
    rounds: int = 2,
    time_budget_s: float = 30.0,
) -> tuple[Plan, object, dict]:
    """Local search: re-plan one UAV at a time against the others (kept if it improves).

    UAV d's new path is the max-weight path over the (zone, battery) graph where
    covering (k,z) is worth m(k,z) = max_a T(a,z)·Wsum(a,k)/N(a,k) (the allocation LP's
    window duals, i.e. the marginal value of capacity there) when no other UAV covers z
    at k, plus a small value for any uncovered zone.  A candidate is accepted only if the
    re-allocated objective (or, at equal objective, the total throughput) improves.
    """
    t0 = time.perf_counter()
    D, K, Z = instance.drones, instance.steps, instance.n_zones
    T, N = instance.T_mbps, instance.N
    accepted = tried = 0
    cover = net.arc_kind == COVER
    for _ in range(rounds):
        improved = False
        for d in range(D):
            if time.perf_counter() - t0 > time_budget_s:
                break
            w = alloc.info.get("window_duals")
            Ws = window_weights(instance, w if w is not None else np.zeros_like(N))
            q = np.divide(Ws, N, out=np.zeros_like(Ws), where=N > 0)
            m = np.max(q.T[:, :, None] * T[None, :, :], axis=1)  # (K, Z)
            m = m / max(m.max(), 1e-300)
            others = plan.coverage_count(Z) - np.bincount(
                np.arange(K)[plan.action[d] == COVER] * Z + plan.zone[d][plan.action[d] == COVER], minlength=K * Z
            ).reshape(K, Z)
            val = np.where(others == 0, m + 1e-3, 0.0)
            weight = np.where(cover, val[net.arc_k, net.arc_z], 0.0)
            arcs = best_path(net, weight, start_zone=int(net.start_zone[d]))
            cand = Plan(plan.action.copy(), plan.zone.copy(), plan.to_zone.copy(), plan.battery_after.copy())
            cand.action[d] = net.arc_kind[arcs]
            cand.zone[d] = net.arc_z[arcs]
            cand.to_zone[d] = net.arc_z2[arcs]
            cand.battery_after[d] = net.state_b[net.arc_to[arcs]]
            tried += 1
            res = allocate_spectrum(instance, cand)
            tol = 1e-7 * max(1.0, abs(alloc.objective))
            if res.objective > alloc.objective + tol or (
                res.objective >= alloc.objective - tol and res.total_throughput_mbps > alloc.total_throughput_mbps * (1 + 1e-6)
            ):
                plan, alloc = cand, res
                accepted += 1
                improved = True
        if not improved:
            break
    return plan, alloc, {"local_search_tried": tried, "local_search_accepted": accepted,
                         "local_search_seconds": time.perf_counter() - t0}
ROUNDINGS = ("flow", "paper")
MODELS = ("auto", "full", "pooled", "dual")

#: ``model="auto"`` relaxes the full LP up to this many (estimated) share variables and
#: flight arcs, and uses the Lagrangian-dual planner (``"dual"``) above.
FULL_LP_MAX_SHARES = 150_000
FULL_LP_MAX_ARCS = 150_000


def estimated_share_vars(instance: Instance) -> int:
    """Σ over areas that enter the objective of (#steps with N > 0)·(#zones with T > 0):
    an upper estimate of the full LP's share columns (before the coverable filter)."""
    served = instance.servable().any(axis=1)
    steps_with_n = (instance.N > 0).sum(axis=1)
    zones_heard = (instance.T_mbps > 0).sum(axis=1)
    return int(np.sum(np.where(served, steps_with_n * zones_heard, 0)))


def choose_model(instance: Instance, net: FlightNetwork) -> str:
    """``"full"`` when the full LP is small enough to solve in seconds, else ``"dual"``."""
    if net.n_arcs <= FULL_LP_MAX_ARCS and estimated_share_vars(instance) <= FULL_LP_MAX_SHARES:
        return "full"
    return "dual"


def round_flow(net: FlightNetwork, x_star: np.ndarray, drones: int) -> np.ndarray:
    """Integral D-unit flow maximising Σ x*·x, capacity ⌈x*⌉ on the support (TU network LP)."""
    M, lo, hi = network_rows(net, drones)
    cap = np.where(x_star > 1e-6, np.ceil(x_star - 1e-6), 0.0)
    cap = np.minimum(cap, float(drones))
    for attempt in range(2):
        r = highs.solve(x_star + 1e-9, M, lo, hi, np.zeros(net.n_arcs), cap, solver="simplex")
        if r.x is not None and r.status == "Optimal":
            x = r.x
            if np.abs(x - np.rint(x)).max(initial=0.0) > 1e-6:  # not a vertex: force integrality
                r = highs.solve(
                    x_star + 1e-9, M, lo, hi, np.zeros(net.n_arcs), cap,
                    integrality=np.ones(net.n_arcs, bool),
                )
                x = r.x
            return np.rint(x)
        cap = np.full(net.n_arcs, float(drones))  # support broken by tolerances: allow all arcs
    raise SolverError(f"rounding flow LP failed: {r.status}", field="rounding")


def _fractional_paths(net: FlightNetwork, x_star: np.ndarray, max_paths: int) -> list[tuple[float, np.ndarray]]:
    """Greedy path decomposition of a fractional flow (heaviest arc first), deterministic."""
    K = net.steps
    rem = np.where(x_star > 1e-9, x_star, 0.0).copy()
    start = np.searchsorted(net.arc_from, np.arange(net.n_states), side="left")
    stop = np.searchsorted(net.arc_from, np.arange(net.n_states), side="right")
    first = np.flatnonzero(net.arc_k == 0)
    paths = []
    while len(paths) < max_paths:
        a0 = first[np.argmax(rem[first])]
        if rem[a0] <= 1e-7:
            break
        arcs = [a0]
        for _ in range(1, K):
            s = net.arc_to[arcs[-1]]
            lo, hi = start[s], stop[s]
            if hi <= lo:
                break
            arcs.append(lo + int(np.argmax(rem[lo:hi])))
        arcs = np.array(arcs)
        wgt = float(rem[arcs].min())
        if wgt <= 1e-9:
            break
        rem[arcs] -= wgt
        paths.append((wgt, arcs))
    return paths


def round_paper(
    instance: Instance, net: FlightNetwork, x_star: np.ndarray, *, max_paths: int | None = None
) -> tuple[Plan, dict]:
    """The paper's "highest relaxed variable per step" rounding with a counted repair."""
    D, K = instance.drones, instance.steps
    paths = _fractional_paths(net, x_star, max_paths or 50 * D)
    # deal each site's paths (heaviest first) to the UAVs starting there, capacity 1 each:
    # per-UAV relaxed values (the LP fixes how many UAVs leave each site)
    paths.sort(key=lambda p: -p[0])
    per_uav: list[list[tuple[float, np.ndarray]]] = [[] for _ in range(D)]
    for z0 in np.unique(net.start_zone):
        uavs = np.flatnonzero(net.start_zone == z0)
        mine = [(w, arcs) for w, arcs in paths if net.arc_z[arcs[0]] == z0]
        total = sum(w for w, _ in mine)
        scale = len(uavs) / total if total > 0 else 1.0
        i, room = 0, 1.0
        for w, arcs in mine:
            w = w * scale
            while w > 1e-12 and i < len(uavs):
                take = min(w, room)
                per_uav[int(uavs[i])].append((take, arcs))
                w -= take
                room -= take
                if room <= 1e-12:
                    i, room = i + 1, 1.0
    Zn = instance.n_zones
    # action key (kind, z, z2) → value, per UAV and step
    key_of_arc = (net.arc_kind.astype(np.int64) * Zn + net.arc_z) * Zn + net.arc_z2
    start = np.searchsorted(net.arc_from, np.arange(net.n_states), side="left")
    stop = np.searchsorted(net.arc_from, np.arange(net.n_states), side="right")
    teleports = battery_fixes = 0
    action = np.zeros((D, K), dtype=np.int8)
    zone = np.zeros((D, K), dtype=np.int64)
    to_zone = np.zeros((D, K), dtype=np.int64)
    batt = np.zeros((D, K), dtype=np.int64)
    R = instance.recharge_zones
    for d in range(D):
        vals: list[dict[int, float]] = [dict() for _ in range(K)]
        for w, arcs in per_uav[d]:
            for a in arcs:
                k = int(net.arc_k[a])
                key = int(key_of_arc[a])
                vals[k][key] = vals[k].get(key, 0.0) + w
        # start at the UAV's own site (the same rule for every strategy)
        state = int(net.start_state[d])
        for k in range(K):
            vk = vals[k]
            lo, hi = start[state], stop[state]
            allowed = key_of_arc[lo:hi]
            if vk:
                chosen = max(sorted(vk), key=lambda kk: vk[kk])
                hit = np.flatnonzero(allowed == chosen)
                if len(hit):
                    a = lo + int(hit[0])
                else:
                    if (chosen // Zn) % Zn != net.state_z[state]:
                        teleports += 1
                    else:
                        battery_fixes += 1
                    score = np.array([vk.get(int(x), 0.0) for x in allowed])
                    a = lo + int(np.argmax(score))  # ties: first arc in network order
            else:
                a = lo  # no relaxed value at all: first allowed arc
            action[d, k] = net.arc_kind[a]
            zone[d, k] = net.arc_z[a]
            to_zone[d, k] = net.arc_z2[a]
            batt[d, k] = net.state_b[net.arc_to[a]]
            state = int(net.arc_to[a])
    plan = Plan(action=action, zone=zone, to_zone=to_zone, battery_after=batt)
    return plan, {"teleports": teleports, "battery_violations": battery_fixes, "fractional_paths": len(paths)}


def plan_relaxed(
    instance: Instance,
    *,
    method: str = "choose",
    time_limit_s: float | None = 600,
    rounding: str = "flow",
    model: str = "auto",
    run_crossover: bool | None = None,
    allocation_time_limit_s: float | None = None,
    improve_rounds: int = 2,
    improve_time_s: float = 60.0,
    gap_target: float = 0.05,
    milp_polish: bool | None = None,
    verbose: bool = False,
) -> PlanResult:
    """LP relaxation + feasible rounding + spectrum allocation (module docstring).

    ``model="full"`` relaxes the flow model of :func:`build_model`; ``model="pooled"``
    the much smaller pooled-capacity relaxation of :func:`build_pooled_model` (a
    relaxation of the full LP, so still a valid bound; the reported ``upper_bound`` is
    then the Lagrangian bound of the FULL problem at the pooled LP's duals, which is
    valid whatever the multipliers).  ``model="dual"`` skips the LP: the Lagrangian-dual
    planner of :func:`~pipeline.planning.lagrangian.plan_dual` (greedy per-UAV longest
    paths priced by the dual, a bound U(α, w) valid for the full problem, stopping at
    ``gap_target``).  ``model="auto"`` (default) takes ``"full"`` when the full LP is
    small (:func:`choose_model`), else ``"dual"``.  ``milp_polish`` (default: on with
    ``model="auto"``): when the rounded plan's certified gap exceeds ``gap_target``, the
    flow MILP (same network) is run with ``mip_rel_gap = gap_target`` in the remaining
    time; its plan replaces the rounded one if better and its dual bound joins the bounds
    (measured on the test instances: rounding + local search alone is up to 45 % below
    the optimum there).  ``method`` picks the HiGHS LP
    algorithm (LP models only).
    """
    if model not in MODELS:
        raise InstanceError(f"model={model!r}; expected one of {MODELS}", field="model")
    if method not in METHODS:
        raise InstanceError(f"method={method!r}; expected one of {METHODS}", field="method")
    if rounding not in ROUNDINGS:
        raise InstanceError(f"rounding={rounding!r}; expected one of {ROUNDINGS}", field="rounding")
    t0 = time.perf_counter()
    net = build_network(instance)
    if milp_polish is None:
        milp_polish = model == "auto"
    if model == "auto":
        model = choose_model(instance, net)
    if model == "dual":
        return _plan_dual_result(
            instance, net, t0, time_limit_s=time_limit_s, gap_target=gap_target,
            allocation_time_limit_s=allocation_time_limit_s,
        )
    pooled = model == "pooled"
    model = build_pooled_model(instance, network=net) if pooled else build_model(instance, network=net)
    build_s = time.perf_counter() - t0
    r = highs.solve(
        model.c, model.A, model.row_lo, model.row_hi, model.col_lo, model.col_hi,
        solver=method, time_limit_s=time_limit_s, verbose=verbose, run_crossover=run_crossover,
    )
    if r.x is None:
        raise SolverError(f"LP relaxation ended without a solution: {r.status}", field="relaxed")
    x_star = np.clip(model.block(r.x, "arc"), 0.0, None)
    bounds = {}
    if r.optimal:
        bounds["pooled_lp" if pooled else "lp"] = r.objective
    if r.row_dual is not None:
        alpha, w = dual_multipliers(model, r.row_dual, instance)
        lb = lagrangian_bound(instance, net, alpha, w)
        bounds["lagrangian"] = lb["bound"]
    t1 = time.perf_counter()
    repairs: dict = {}
    if rounding == "flow":
        plan = decompose_flow(net, round_flow(net, x_star, instance.drones), instance.drones)
    else:
        plan, repairs = round_paper(instance, net, x_star)
    round_s = time.perf_counter() - t1
    alloc = allocate_spectrum(instance, plan, time_limit_s=allocation_time_limit_s)
    if improve_rounds > 0:
        plan, alloc, ls = improve_plan(instance, net, plan, alloc, rounds=improve_rounds, time_budget_s=improve_time_s)
        repairs.update(ls)
    ub = min(bounds.values()) if bounds else float("inf")
    if milp_polish and relative_gap(alloc.objective, ub) > gap_target:
        left = None if time_limit_s is None else time_limit_s - (time.perf_counter() - t0)
        if left is None or left > 1.0:
            mm = build_model(instance, network=net, integral=True)
            rm = highs.solve(
                mm.c, mm.A, mm.row_lo, mm.row_hi, mm.col_lo, mm.col_hi, integrality=mm.integrality,
                time_limit_s=left, mip_gap=gap_target * 0.9, verbose=verbose,
            )
            repairs["milp_polish_status"] = rm.status
            repairs["milp_polish_seconds"] = rm.solve_seconds
            if np.isfinite(rm.dual_bound):
                bounds["milp"] = rm.dual_bound
            if rm.x is not None:
                p2 = decompose_flow(net, mm.block(rm.x, "arc"), instance.drones)
                a2 = allocate_spectrum(instance, p2, time_limit_s=allocation_time_limit_s)
                if a2.objective > alloc.objective:
                    plan, alloc = p2, a2
        ub = min(bounds.values()) if bounds else float("inf")
    ub = max(ub, alloc.objective) if np.isfinite(ub) else ub
    return PlanResult(
        plan=plan,
        allocation=alloc.allocation,
        objective=alloc.objective,
        upper_bound=ub,
        gap=relative_gap(alloc.objective, ub),
        solve_seconds=time.perf_counter() - t0,
        status=r.status,
        proven_optimal=False,
        total_throughput_mbps=alloc.total_throughput_mbps,
        report={
            "method": f"relaxed-{'pooled' if pooled else 'full'}-{r.algorithm}",
            "lp_status": r.status,
            "rounding": rounding,
            "size": model.size,
            "lp_objective": r.objective,
            "bounds": bounds,
            "build_seconds": build_s,
            "lp_seconds": r.solve_seconds,
            "rounding_seconds": round_s,
            "allocation_seconds": alloc.solve_seconds,
            **repairs,
        },
    )


def _plan_dual_result(
    instance: Instance,
    net: FlightNetwork,
    t0: float,
    *,
    time_limit_s: float | None,
    gap_target: float,
    allocation_time_limit_s: float | None,
) -> PlanResult:
    """:func:`plan_relaxed` with ``model="dual"``: plan_dual, then the lexicographic
    allocation of the best flights."""
    build_s = time.perf_counter() - t0
    res = plan_dual(
        instance, time_limit_s=None if time_limit_s is None else 0.85 * time_limit_s,
        gap_target=gap_target, network=net,
    )
    plan = res["plan"]
    try:  # stage one already ran inside plan_dual: only the lexicographic stage here
        alloc = allocate_spectrum(
            instance, plan, time_limit_s=allocation_time_limit_s, known_max_min=res["alloc"].stage1_objective
        )
    except SolverError:
        alloc = res["alloc"]
    if alloc.objective < res["alloc"].objective * (1 - 1e-6):  # keep the max-min if stage two lost it
        alloc = res["alloc"]
    ub = max(res["bound"], alloc.objective)
    gap = relative_gap(alloc.objective, ub)
    return PlanResult(
        plan=plan,
        allocation=alloc.allocation,
        objective=alloc.objective,
        upper_bound=ub,
        gap=gap,
        solve_seconds=time.perf_counter() - t0,
        status="Optimal" if gap <= 1e-6 else ("Gap target met" if gap <= gap_target else "Feasible"),
        proven_optimal=gap <= 1e-6,
        total_throughput_mbps=alloc.total_throughput_mbps,
        report={
            "method": "relaxed-dual",
            "lp_status": "none",
            "rounding": "greedy-dual-paths",
            "size": {"arcs": net.n_arcs, "states": net.n_states, "rows": 0, "cols": 0, "nnz": 0},
            "lp_objective": float("nan"),
            "bounds": {"lagrangian": res["bound"]},
            "build_seconds": build_s,
            "lp_seconds": 0.0,
            "dual_history": res["history"],
            "allocation_seconds": alloc.solve_seconds,
        },
    )

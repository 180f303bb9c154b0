"""The floor of a planner: the ``stay`` plan and its eq. (10) allocation (issue 19).

A planner that returns less than the trivial plan is wrong whatever its time limit.  The
trivial plan is the ``stay`` strategy's (:func:`~pipeline.planning.stay.stay_plan`: every
UAV at its start site, covering or recharging).  :func:`stay_floor` solves its
allocation LP once (eq. 10 over eqs. 6-9, the first level of every objective's
allocation), keeping the shares, so that

* the stay flights are always a candidate of :func:`~pipeline.planning.optimized.plan_optimized`
  (their score known, no second LP), and
* when the final allocation of the chosen flights falls back (the time limit cut its
  first LP: the paper's LP or the equal split), :func:`keep_better` returns the stay plan
  with these shares if they are better (eq. (10) first, then the build's next criterion).

Measured on the default city (20 UAVs, 150 steps, docs/benchmarks.md "Short limits"):
the stay plan's LP is not small — 18,000 share columns, 4,673 servable pairs (every
servable pair is in reach of a site) — its eq. (10) LP takes 12.7 s by the interior point at load 6.

:func:`floor_bound` is a certified bound U(α, w)
(:func:`~pipeline.planning.lagrangian.lagrangian_bound`, valid for any α, w ≥ 0) at the
stay LP's pair duals w and α = m(w) (their capacity values): what a run reports when
its time limit leaves no room for the column generation; :func:`floor_alpha_bound` the
best α for the same w (a small coverage LP), never above it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pipeline.errors import SolverError
from pipeline.planning import highs
from pipeline.planning.allocation import AllocationResult, min_avg_per_vehicle_mbps
from pipeline.planning.allocation_lp import AllocationLp, build_allocation_lp, plan_capacity
from pipeline.planning.coverage_dual import CoverageDual, alpha_for_weights
from pipeline.planning.flow_model import ROW_MAXMIN
from pipeline.planning.instance import Allocation, Instance, Plan
from pipeline.planning.lagrangian import capacity_value, lagrangian_bound, normalise_weights
from pipeline.planning.network import FlightNetwork, plan_arcs
from pipeline.planning.stay import stay_plan

#: two eq. (10) values this close (relative) are equal (solver tolerances)
SAME = 1e-5


@dataclass
class StayFloor:
    """The stay plan (full horizon), its flights on the cut network (None if they leave
    it), its eq. (10) allocation and value, whether the LP was solved to optimality (else
    the equal split), the LP's seconds and its pair duals w(a,k) (None without duals)."""

    plan: Plan
    arcs: np.ndarray | None
    result: AllocationResult
    optimal: bool
    seconds: float
    w: np.ndarray | None

    @property
    def objective(self) -> float:
        return float(self.result.objective)


def _prefix(plan: Plan, steps: int) -> Plan:
    return Plan(action=plan.action[:, :steps], zone=plan.zone[:, :steps], to_zone=plan.to_zone[:, :steps],
                battery_after=plan.battery_after[:, :steps])


def stay_arcs(plan: Plan, net: FlightNetwork) -> np.ndarray | None:
    """The stay flights' arcs on ``net`` (its first ``net.steps`` steps), None if they leave it."""
    try:
        return plan_arcs(net, _prefix(plan, net.steps))
    except SolverError:
        return None


#: :func:`stay_floor`: the eq. (10) LP of the stay flights is solved only within this many
#: seconds by default (``lp_limit_s``); past it the floor is the per-step max-min
#: allocation (:func:`step_allocation`).  Measured on late-decay:0 (43,144 pairs, 91k
#: shares, 1.35M nonzeros: every μ̄ row reads H = 30 throughputs), load 1-4: the LP 75 s
#: by the interior point without crossover, 130 s with it (106-170 s in 600 s runs at
#: load 4-6, which left no time for the master); the per-step allocation about 1 s for the
#: same 0.041461 (the bottleneck is one step's)
FLOOR_LP_DEFAULT_S = 30.0


def step_allocation(instance: Instance, lp: AllocationLp) -> tuple[np.ndarray, np.ndarray | None]:
    """A feasible allocation of the stay flights without the window rows: at every step k
    on its own, max t_k s.t. Σ_z T(a,z)·s(a,k,z) ≥ t_k·N(a,k) for every area with a share
    column at k (eq. 8) and Σ_a s(a,k,z) ≤ min(1, c(k,z)) (eqs. 6-7); one small LP per
    step (dual simplex).  μ̄(a,k) (eq. 9) averages these μ, so the eq. (10) value of the
    shares is at least min_k t_k over the steps a servable pair's window has shares at; it
    is computed from the shares (a feasible plan value, at most the eq. (10) LP's).
    Returns (shares per share column of ``lp``, w(a,k) ≥ 0: the duals of the μ rows, or
    None when a step's LP has none)."""
    s = np.zeros(len(lp.s_a))
    w: np.ndarray | None = np.zeros(instance.N.shape)
    order = np.argsort(lp.s_k, kind="stable")
    bounds = np.searchsorted(lp.s_k[order], np.arange(instance.steps + 1))
    for k in range(instance.steps):
        idx = order[bounds[k]: bounds[k + 1]]
        if not len(idx):
            continue
        areas, ev = np.unique(lp.s_a[idx], return_inverse=True)
        zones, zi = np.unique(lp.s_z[idx], return_inverse=True)
        n, ne, nz = len(idx), len(areas), len(zones)
        coef = lp.s_T[idx] / instance.N[lp.s_a[idx], k]  # μ(a,k) per unit share (eq. 8)
        A = sp.csc_matrix((np.r_[coef, -np.ones(ne), np.ones(n)],
                           (np.r_[ev, np.arange(ne), ne + zi], np.r_[np.arange(n), np.full(ne, n), np.arange(n)])),
                          shape=(ne + nz, n + 1))
        c = np.r_[np.zeros(n), 1.0]
        row_lo = np.r_[np.zeros(ne), np.full(nz, -np.inf)]
        row_hi = np.r_[np.full(ne, np.inf), lp.capacity[k, zones]]
        r = highs.solve(c, A, row_lo, row_hi, np.zeros(n + 1), np.r_[np.ones(n), np.inf], solver="simplex",
                        threads=1)
        if r.x is None or not r.optimal:
            continue  # this step's areas get no share: still feasible
        s[idx] = r.x[:n]
        if w is not None and r.row_dual is not None:
            w[areas, k] = np.abs(r.row_dual[:ne])
        else:
            w = None
    x = lp.exact_point(s)
    return lp.feasible_shares(x), w


def _lp_floor(instance: Instance, lp: AllocationLp, time_limit_s: float, threads: int | None
              ) -> tuple[Allocation | None, np.ndarray | None, str]:
    """The eq. (10) LP of the stay flights by the interior point without crossover (its
    shares made feasible by :meth:`~pipeline.planning.allocation_lp.AllocationLp.shares`;
    the value is recomputed from them): (allocation or None, w or None, LP status)."""
    r = highs.solve(lp.c, lp.A, lp.row_lo, lp.row_hi, lp.col_lo, lp.col_hi, solver="ipm", run_crossover=False,
                    time_limit_s=max(time_limit_s, 0.01), threads=threads)
    if r.x is None or not r.optimal:
        return None, None, str(r.status)
    w = None
    if r.row_dual is not None:
        w = np.zeros(instance.N.shape)
        w[lp.pair_a, lp.pair_k] = np.abs(lp.row_block(r.row_dual, ROW_MAXMIN))
    return lp.shares(r.x), w, str(r.status)


def stay_floor(instance: Instance, net: FlightNetwork | None = None, *, objective: object = None,
               time_limit_s: float, threads: int | None = None, lp_limit_s: float | None = None) -> StayFloor:
    """The stay plan's allocation: first the per-step max-min shares
    (:func:`step_allocation`, about a second at full size), then the eq. (10) LP
    (:func:`_lp_floor`) within ``lp_limit_s`` (default :data:`FLOOR_LP_DEFAULT_S`; never
    past ``time_limit_s``); the better of the two by eq. (10) (computed from the shares),
    the equal split when neither has shares.  Measured on the default city at load 6: the
    LP 12.7 s with crossover (10.0 s without, 29.3 s by dual simplex: the max-min LP is
    degenerate; 0.6 s against 2.4 s on a 30-area instance).  ``net``: the planner's (cut)
    flight network, for the stay flights' arcs.  ``optimal``: the shares are the LP's
    optimum, or the per-step shares reach the LP's value (a feasible value ≥ the LP's is
    its optimum: never claimed otherwise).  The shares' ``info`` is the objective's
    manifest (so that :func:`pipeline.planning.run.run_strategy` does not re-allocate them)."""
    t0 = time.perf_counter()
    plan = stay_plan(instance)
    arcs = None if net is None else stay_arcs(plan, net)
    lp = build_allocation_lp(instance, plan_capacity(instance, plan))
    w = None
    optimal, rule = False, "equal split (no share column)"
    alloc = lp.equal_split()
    value = min_avg_per_vehicle_mbps(instance, alloc)
    if lp.n_pairs and len(lp.s_a):
        s_step, w = step_allocation(instance, lp)
        step_alloc = lp.shares(lp.exact_point(s_step))
        v_step = min_avg_per_vehicle_mbps(instance, step_alloc)
        if v_step >= value:
            alloc, value, rule = step_alloc, v_step, "per-step max-min shares"
        limit = min(FLOOR_LP_DEFAULT_S if lp_limit_s is None else lp_limit_s,
                    time_limit_s - (time.perf_counter() - t0))
        lp_alloc, w_lp, lp_status = _lp_floor(instance, lp, limit, threads) if limit > 0 else (None, None, "no time")
        if lp_alloc is not None:
            v_lp = min_avg_per_vehicle_mbps(instance, lp_alloc)
            optimal = True  # the LP solved: its value (or a per-step one above it) is the optimum
            w = w_lp if w_lp is not None else w
            if v_lp >= value * (1 - SAME):
                alloc, value, rule = lp_alloc, v_lp, "eq. (10) LP"
        else:
            rule += f" (eq. (10) LP {lp_status})"
    seconds = time.perf_counter() - t0
    res = eq10_result(instance, alloc, objective, status=f"stay floor: {rule}", optimal=optimal, seconds=seconds,
                      size=lp.size, rule="stay floor (eq. 10 LP)")
    return StayFloor(plan=plan, arcs=arcs, result=res, optimal=optimal, seconds=seconds, w=w)


def eq10_result(instance: Instance, alloc: Allocation, objective: object, *, status: str, optimal: bool,
                seconds: float, size: dict, rule: str) -> AllocationResult:
    """The :class:`~pipeline.planning.allocation.AllocationResult` of shares chosen for
    eq. (10) alone (the stay floor's; the scorer's of the planner's flights when the final
    allocation fell back): eq. (10) recomputed from the shares; leximin's level 1 is
    certified when the shares are the LP's optimum (``optimal``), no later level is
    claimed; ``info`` is the objective's manifest (so that
    :func:`pipeline.planning.run.run_strategy` does not re-allocate them)."""
    value = min_avg_per_vehicle_mbps(instance, alloc)
    levels = [{"level": 1, "value": value, "bound": value, "pairs": None, "rule": rule}] if optimal else []
    name = getattr(objective, "name", "paper")
    own = value  # the objective's own scalar: eq. (10) for paper and leximin, Σ utility for alpha-fair
    if name == "alpha-fair" and hasattr(objective, "utility"):
        mubar = instance.mubar_mbps(alloc.throughput_mbps(instance))
        own = float(objective.utility(mubar[instance.servable()]))
    alloc.info = {**(objective.manifest() if hasattr(objective, "manifest") else {}),
                  "levels": levels, "objective_value": own, "status": status, "seconds": seconds}
    return AllocationResult(
        allocation=alloc, objective=value,
        total_throughput_mbps=float(np.sum(instance.T_mbps[alloc.area, alloc.zone] * alloc.share)),
        solve_seconds=seconds, size=size, status=status, stage1_objective=value, info=alloc.info,
        levels=levels, objective_value=own, objective_name=str(name),
    )


def floor_bound(cut: Instance, net: FlightNetwork, w_ak: np.ndarray | None) -> float:
    """U(α, w) at w = the stay LP's pair duals (uniform over the servable pairs without
    them) and α = m(w), the capacity values (:func:`~pipeline.planning.lagrangian.capacity_value`):
    a certified bound on eq. (10) over all plans (any α, w ≥ 0), one longest path per
    site.  ``cut``: the planner's cut instance (its steps are ``net``'s)."""
    if not cut.servable().any():
        return 0.0
    wn = _floor_weights(cut, w_ak)
    m, _ = capacity_value(cut, wn, net.coverable())
    return float(lagrangian_bound(cut, net, m, wn)["bound"])


def _floor_weights(cut: Instance, w_ak: np.ndarray | None) -> np.ndarray:
    """The stay LP's pair duals on ``cut``'s steps, normalised over the servable pairs
    (uniform when they are missing or all zero there)."""
    srv = cut.servable()
    w = np.zeros(cut.N.shape) if w_ak is None else np.asarray(w_ak, dtype=float)[:, : cut.steps]
    if not (w[srv] > 0).any():
        w = srv.astype(float)
    return normalise_weights(cut, w, srv)


#: :func:`floor_alpha_bound`'s share of the planning budget (its coverage LP converged in
#: 0.8 s on late-decay:0, 2 rounds)
FLOOR_ALPHA_SHARE = 0.02


def floor_alpha_dual(cut: Instance, net: FlightNetwork, w_ak: np.ndarray | None, *,
                     paths: list[tuple[int, np.ndarray]] | None = None,
                     time_limit_s: float | None = 10.0) -> CoverageDual | None:
    """:func:`floor_alpha_bound`'s coverage LP run (its α and w: a start for the bound's
    polish, :mod:`pipeline.planning.bound_polish`); None when nothing is servable."""
    if not cut.servable().any():
        return None
    return alpha_for_weights(cut, net, _floor_weights(cut, w_ak), paths=paths, time_limit_s=time_limit_s)


def floor_alpha_info(res: CoverageDual | None) -> tuple[float, dict]:
    """(bound, the run's figures) of a :func:`floor_alpha_dual` run (0 over no pair)."""
    if res is None:
        return 0.0, {"rounds": 0, "converged": True, "seconds": 0.0}
    return float(res.bound), {"rounds": res.rounds, "converged": res.converged, "seconds": res.seconds,
                              "coverage_lp": res.lp_value}


def floor_alpha_bound(cut: Instance, net: FlightNetwork, w_ak: np.ndarray | None, *,
                      paths: list[tuple[int, np.ndarray]] | None = None,
                      time_limit_s: float | None = 10.0) -> tuple[float, dict]:
    """U*(w) = min_α U(α, w) at the same w as :func:`floor_bound` (the stay LP's pair
    duals, uniform without them), by the coverage LP of
    :func:`~pipeline.planning.coverage_dual.alpha_for_weights` (``paths``: its first
    columns): a certified bound on eq. (10) over all plans, never above
    :func:`floor_bound`'s (its α = m(w) is one of the α it evaluates).  Measured on
    late-decay:0 (43,144 servable pairs): 0.6220 in 0.8 s (converged, 2 rounds) where
    :func:`floor_bound` gives 0.8408.  Returns (bound, the run's figures)."""
    return floor_alpha_info(floor_alpha_dual(cut, net, w_ak, paths=paths, time_limit_s=time_limit_s))


def _sorted_mubar(instance: Instance, res: AllocationResult) -> np.ndarray:
    mubar = instance.mubar_mbps(res.allocation.throughput_mbps(instance))
    return np.sort(mubar[instance.servable()])


def fell_back(res: AllocationResult) -> bool:
    """True when an allocation's first LP did not finish (:func:`~pipeline.planning.objectives.allocate`'s
    fallbacks: the equal split, the paper's LP in place of leximin's first level, a
    truncated eq. (10) LP): its shares are not the objective's optimum for its flights."""
    status = str(res.status)
    return "equal split" in status or "not solved" in status or status.startswith("eq. (10) LP:")


def floor_is_better(instance: Instance, floor: StayFloor, res: AllocationResult, objective: str) -> bool:
    """The stay floor to be returned in place of ``res`` (``objective``: the build's
    objective's name): eq. (10) higher by more than :data:`SAME` (relative); or, eq. (10)
    tied and ``res`` a fallback (:func:`fell_back`), the build's next criterion higher:
    ``leximin`` the sorted μ̄ vector (at the first rank differing by more than
    :data:`SAME`), ``paper`` the total throughput.  ``alpha-fair`` (whose shares trade
    eq. (10) for the utility): only a fallback, and only for a higher utility."""
    if objective == "alpha-fair":
        return fell_back(res) and floor.optimal and floor.result.objective_value > float(res.objective_value)
    a, b = floor.objective, float(res.objective)
    tol = SAME * max(abs(a), abs(b), 1e-12)
    if abs(a - b) > tol:
        return a > b
    if not fell_back(res) or not floor.optimal:
        return False
    if objective == "leximin":
        x, y = _sorted_mubar(instance, floor.result), _sorted_mubar(instance, res)
        diff = np.abs(x - y) > SAME * np.maximum(np.maximum(np.abs(x), np.abs(y)), 1e-12)
        return bool(diff.any() and x[int(np.argmax(diff))] > y[int(np.argmax(diff))])
    ta, tb = floor.result.total_throughput_mbps, float(res.total_throughput_mbps)
    return ta > tb + SAME * max(abs(ta), abs(tb), 1e-12)


__all__ = ["FLOOR_ALPHA_SHARE", "FLOOR_LP_DEFAULT_S", "StayFloor", "eq10_result", "fell_back", "floor_alpha_bound",
           "floor_alpha_dual", "floor_alpha_info", "floor_bound", "floor_is_better",
           "stay_arcs", "stay_floor", "step_allocation"]

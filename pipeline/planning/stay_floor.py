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
its time limit leaves no room for the column generation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pipeline.errors import SolverError
from pipeline.planning import highs
from pipeline.planning.allocation import AllocationResult, min_avg_per_vehicle_mbps
from pipeline.planning.allocation_lp import build_allocation_lp, plan_capacity
from pipeline.planning.flow_model import ROW_MAXMIN
from pipeline.planning.instance import Instance, Plan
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


def stay_floor(instance: Instance, net: FlightNetwork | None = None, *, objective: object = None,
               time_limit_s: float, threads: int | None = None) -> StayFloor:
    """The stay plan's eq. (10) allocation LP by the interior point with crossover (a
    vertex: exact shares), within ``time_limit_s``; without an optimal solution, the
    equal split.  Measured on the default city at load 6: 12.7 s (10.0 s without
    crossover, 29.3 s by dual simplex: the max-min LP is degenerate; 0.6 s against 2.4 s
    on a 30-area instance).  ``net``: the planner's (cut) flight network, for the stay flights' arcs.
    The shares' ``info`` is the objective's manifest (so that
    :func:`pipeline.planning.run.run_strategy` does not re-allocate them)."""
    t0 = time.perf_counter()
    plan = stay_plan(instance)
    arcs = None if net is None else stay_arcs(plan, net)
    lp = build_allocation_lp(instance, plan_capacity(instance, plan))
    w = None
    optimal, lp_status = False, "no share column"
    alloc = lp.equal_split()
    if lp.n_pairs and len(lp.s_a):
        r = highs.solve(lp.c, lp.A, lp.row_lo, lp.row_hi, lp.col_lo, lp.col_hi, solver="ipm",
                        time_limit_s=max(time_limit_s, 0.01), threads=threads)
        if r.status == "Not Set" and threads is not None:
            # HiGHS refuses a ``threads`` other than its global scheduler's (set by the
            # process's first default-threaded run) and solves nothing: once more without
            r = highs.solve(lp.c, lp.A, lp.row_lo, lp.row_hi, lp.col_lo, lp.col_hi, solver="ipm",
                            time_limit_s=max(time_limit_s - (time.perf_counter() - t0), 0.01))
        lp_status = str(r.status)
        if r.x is not None and r.optimal:
            alloc, optimal = lp.shares(r.x), True
            if r.row_dual is not None:
                w = np.zeros(instance.N.shape)
                w[lp.pair_a, lp.pair_k] = np.abs(lp.row_block(r.row_dual, ROW_MAXMIN))
    value = min_avg_per_vehicle_mbps(instance, alloc)
    status = "stay floor: eq. (10) LP" if optimal else f"stay floor: eq. (10) LP {lp_status}: equal split"
    levels = [{"level": 1, "value": value, "bound": value, "pairs": None, "rule": "stay floor (eq. 10 LP)"}] \
        if optimal else []
    name = getattr(objective, "name", "paper")
    own = value  # the objective's own scalar: eq. (10) for paper and leximin, Σ utility for alpha-fair
    if name == "alpha-fair" and hasattr(objective, "utility"):
        mubar = instance.mubar_mbps(alloc.throughput_mbps(instance))
        own = float(objective.utility(mubar[instance.servable()]))
    seconds = time.perf_counter() - t0
    alloc.info = {**(objective.manifest() if hasattr(objective, "manifest") else {}),
                  "levels": levels, "objective_value": own, "status": status, "seconds": seconds}
    res = AllocationResult(
        allocation=alloc, objective=value,
        total_throughput_mbps=float(np.sum(instance.T_mbps[alloc.area, alloc.zone] * alloc.share)),
        solve_seconds=seconds, size=lp.size, status=status, stage1_objective=value, info=alloc.info,
        levels=levels, objective_value=own, objective_name=str(name),
    )
    return StayFloor(plan=plan, arcs=arcs, result=res, optimal=optimal, seconds=seconds, w=w)


def floor_bound(cut: Instance, net: FlightNetwork, w_ak: np.ndarray | None) -> float:
    """U(α, w) at w = the stay LP's pair duals (uniform over the servable pairs without
    them) and α = m(w), the capacity values (:func:`~pipeline.planning.lagrangian.capacity_value`):
    a certified bound on eq. (10) over all plans (any α, w ≥ 0), one longest path per
    site.  ``cut``: the planner's cut instance (its steps are ``net``'s)."""
    srv = cut.servable()
    if not srv.any():
        return 0.0
    w = np.zeros(cut.N.shape) if w_ak is None else np.asarray(w_ak, dtype=float)[:, : cut.steps]
    if not (w[srv] > 0).any():
        w = srv.astype(float)
    wn = normalise_weights(cut, w, srv)
    m, _ = capacity_value(cut, wn, net.coverable())
    return float(lagrangian_bound(cut, net, m, wn)["bound"])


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


__all__ = ["StayFloor", "fell_back", "floor_bound", "floor_is_better", "stay_arcs", "stay_floor"]

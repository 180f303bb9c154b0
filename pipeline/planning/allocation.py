"""The spectrum-allocation LP on fixed flights (paper eqs. 6-10 with γ given).

With the flights fixed, c(k,z) UAVs cover zone z at step k, and the shares
s(a,k,z) = Σ_d φ(a,d,k,z) solve

    max t   s.t.  μ̄(a,k) ≥ t            on the servable (a,k)        (eq. 10)
                  Σ_a s(a,k,z) ≤ min(1, c(k,z))                       (eqs. 6-7 summed)
                  μ(a,k) = Σ_z T(a,z) s(a,k,z) / N(a,k)              (eq. 8)

and then, lexicographically (``lexicographic=True``):

2. (``fair_totals``, beyond the paper; ``"auto"``: up to :data:`FAIR_TOTALS_MAX_SHARES`
   share variables) max x_min, the smallest area total
   x_a = Σ_{k,z} T(a,z)·s(a,k,z) over the areas that can get any share, subject to
   t ≥ t* − tol: the capacity the max-min bottleneck does not need is shared so that the
   worst-served area's total (what Jain's index is computed on) is as high as possible;
3. max Σ T(a,z)·s(a,k,z) subject to t ≥ t* − tol and x_min ≥ x_min* − tol, so that
   capacity still free after that serves vehicles too, never idle.

Without stage 2 (``fair_totals=False``) stage 3 alone is the issue's "most total
throughput that keeps the max-min value": measured on the default city it hands the slack
to whichever areas the LP vertex picks (Jain 0.14).  Variables exist only for
covered (k,z), pairs with T(a,z) > 0 and steps with N(a,k) > 0 (a share given to an
area without vehicles serves nobody), for areas that enter the objective.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from pipeline.errors import InstanceError, SolverError
from pipeline.planning import highs
from pipeline.planning.flow_model import ROW_MAXMIN, FlowModel, build_model
from pipeline.planning.instance import Allocation, Instance, Plan

#: Up to this many share variables ``fair_totals="auto"`` runs the fair-totals stage (each
#: extra stage is one more LP: on the 500-area decay instance, 164k shares, it took the
#: allocation from ~100 s to 406 s, too close to the 10-minute budget).
FAIR_TOTALS_MAX_SHARES = 100_000

#: Above this many share variables ``allocate_spectrum(solver="auto")`` uses IPM.
SIMPLEX_MAX_SHARES = 60_000


@dataclass
class AllocationResult:
    """``allocation`` (shares > 0), ``objective`` (eq. 10: min μ̄ over servable pairs,
    Mbit/s per vehicle, recomputed from the returned shares, whatever the objective the
    shares were chosen for), ``total_throughput_mbps`` (Σ_{a,k,z} T·share),
    ``solve_seconds`` (every stage), ``size`` (LP rows/cols/nnz), ``status`` (status of
    the last stage).  ``levels``: the leximin levels certified (dicts ``level``,
    ``value``, ``pairs`` fixed at it, ...; leximin only); ``objective_value``: the chosen
    objective's own scalar (eq. 10's value for ``paper``/``leximin``, Σ μ̄^(1−α)/(1−α)
    for ``alpha-fair``); ``objective_name``: which objective chose the shares."""

    allocation: Allocation
    objective: float
    total_throughput_mbps: float
    solve_seconds: float
    size: dict
    status: str
    stage1_objective: float = float("nan")
    info: dict = field(default_factory=dict)
    levels: list[dict] = field(default_factory=list)
    objective_value: float = float("nan")
    objective_name: str = "paper"


def min_avg_per_vehicle_mbps(instance: Instance, allocation: Allocation) -> float:
    """The paper's objective: min of μ̄(a,k) over the servable (a,k) (0 if none)."""
    srv = instance.servable()
    if not srv.any():
        return 0.0
    mubar = instance.mubar_mbps(allocation.throughput_mbps(instance))
    return float(np.min(mubar[srv]))


def shares_from_solution(model: FlowModel, x: np.ndarray, capacity: np.ndarray | None = None) -> Allocation:
    """Allocation triplets from a solved model, shares > 1e-9, clipped so each (k,z)
    sum ≤ its capacity (scaled down where solver tolerance overshoots)."""
    s = np.clip(model.block(x, "s"), 0.0, 1.0)
    keep = s > 1e-9
    k, z, a, s = model.s_k[keep], model.s_z[keep], model.s_a[keep], s[keep]
    if len(s):
        K = int(k.max()) + 1
        Z = int(z.max()) + 1
        tot = np.zeros((K, Z))
        np.add.at(tot, (k, z), s)
        cap = np.ones((K, Z)) if capacity is None else np.minimum(1.0, capacity[:K, :Z])
        scale = np.where(tot > cap, cap / np.maximum(tot, 1e-300), 1.0)
        s = s * scale[k, z]
    return Allocation(
        step=k.astype(np.int32), zone=z.astype(np.int32), area=a.astype(np.int32), share=s.astype(np.float64)
    )


def allocate_spectrum(
    instance: Instance,
    plan: Plan,
    *,
    lexicographic: bool = True,
    time_limit_s: float | None = None,
    solver: str = "auto",
    tolerance: float = 1e-7,
    known_max_min: float | None = None,
    fair_totals: bool | str = "auto",
) -> AllocationResult:
    """Max-min spectrum allocation on the flights of ``plan`` (see the module docstring).

    ``solver="auto"`` runs dual simplex up to :data:`SIMPLEX_MAX_SHARES` share variables
    and the interior-point method without crossover above (measured on the 500-area,
    150-step decay instance: simplex > 150 s, IPM 24 s; the objective is recomputed from
    the returned shares, so an interior solution is reported honestly).
    ``known_max_min``: the stage-one value t* of an earlier call on the same flights;
    stage one is then skipped (only the lexicographic stage runs).
    Returns an :class:`AllocationResult`; raises :class:`InstanceError` when the plan's
    shape does not match the instance and :class:`SolverError` when HiGHS fails.
    """
    K, Z = instance.steps, instance.n_zones
    deadline = None if time_limit_s is None else time.perf_counter() + float(time_limit_s)

    def remaining() -> float | None:  # every stage gets the time left of ``time_limit_s``
        return None if deadline is None else max(deadline - time.perf_counter(), 0.01)

    if plan.steps != K:
        raise InstanceError(f"plan has {plan.steps} steps, instance K = {K}", field="plan.action")
    if plan.action.size and (plan.zone.min() < 0 or plan.zone.max() >= Z):
        raise InstanceError(f"plan names a zone outside 0..{Z - 1}", field="plan.zone_id")
    cover = plan.coverage_count(Z).astype(float)
    cap = np.minimum(1.0, cover)
    model = build_model(instance, fixed_capacity=cap)
    t_col = model.t_col
    crossover = None
    if solver == "auto":
        solver = "simplex" if len(model.s_a) <= SIMPLEX_MAX_SHARES else "ipm"
        crossover = False if solver == "ipm" else None
    w = np.zeros((instance.n_areas, K))
    if known_max_min is None or not lexicographic or not len(model.s_a):
        r1 = highs.solve(
            model.c, model.A, model.row_lo, model.row_hi, model.col_lo, model.col_hi,
            solver=solver, time_limit_s=remaining(), run_crossover=crossover,
        )
        if r1.x is None:
            raise SolverError(f"allocation LP: {r1.status}", field="allocation")
        seconds = r1.solve_seconds
        t_star = float(r1.x[t_col])
        if r1.row_dual is not None and model.servable_pairs:
            srv_a, srv_k = np.nonzero(instance.servable())
            w[srv_a, srv_k] = np.abs(model.row_block(r1.row_dual, ROW_MAXMIN))
        x, status, algorithm, stage1_status = r1.x, r1.status, r1.algorithm, r1.status
    else:
        seconds, t_star, x, status, algorithm = 0.0, float(known_max_min), None, "not run", solver
        stage1_status = "given"
    x_min_star = float("nan")
    if fair_totals == "auto":
        fair_totals = len(model.s_a) <= FAIR_TOTALS_MAX_SHARES
    if lexicographic and len(model.s_a):
        lo, hi = model.cols["s"]
        col_lo = model.col_lo.copy()
        # keep t within a RELATIVE tolerance of t* (t* is often ~1e-2 Mbit/s per vehicle)
        col_lo[t_col] = min(t_star - tolerance * abs(t_star), model.col_hi[t_col])
        A, row_lo, row_hi, col_hi = model.A, model.row_lo, model.row_hi, model.col_hi
        n = A.shape[1]
        if fair_totals:
            # rows x_a - x_min >= 0 for every area that has a share variable; x_min is column n
            areas, inv = np.unique(model.s_a, return_inverse=True)
            R = sp.csr_matrix(
                (np.r_[model.s_T, -np.ones(len(areas))],
                 (np.r_[inv, np.arange(len(areas))], np.r_[np.arange(lo, hi), np.full(len(areas), n)])),
                shape=(len(areas), n + 1),
            )
            A = sp.vstack([sp.hstack([A, sp.csr_matrix((A.shape[0], 1))]), R], format="csr")
            row_lo = np.r_[row_lo, np.zeros(len(areas))]
            row_hi = np.r_[row_hi, np.full(len(areas), np.inf)]
            col_lo = np.r_[col_lo, 0.0]
            col_hi = np.r_[col_hi, np.inf]
            c_fair = np.zeros(n + 1)
            c_fair[n] = 1.0
            rf = highs.solve(c_fair, A, row_lo, row_hi, col_lo, col_hi,
                             solver=solver, time_limit_s=remaining(), run_crossover=crossover)
            seconds += rf.solve_seconds
            if rf.x is not None and rf.status == "Optimal":  # a truncated stage keeps stage 1's shares
                x_min_star = float(rf.x[n])
                col_lo[n] = max(0.0, x_min_star - tolerance * abs(x_min_star))
                x, status, algorithm = rf.x[:n], rf.status, rf.algorithm
        c2 = np.zeros(A.shape[1])
        c2[lo:hi] = model.s_T
        r2 = highs.solve(
            c2, A, row_lo, row_hi, col_lo, col_hi,
            solver=solver, time_limit_s=remaining(), run_crossover=crossover,
        )
        seconds += r2.solve_seconds
        if r2.x is not None and (r2.status == "Optimal" or x is None):
            x, status = r2.x[:n], r2.status
            algorithm = r2.algorithm
    if x is None:
        raise SolverError(f"allocation LP (lexicographic stage): {status}", field="allocation")
    alloc = shares_from_solution(model, x, cap)
    total = float(np.sum(instance.T_mbps[alloc.area, alloc.zone] * alloc.share))
    return AllocationResult(
        allocation=alloc,
        objective=min_avg_per_vehicle_mbps(instance, alloc),
        total_throughput_mbps=total,
        solve_seconds=seconds,
        size=model.size,
        status=status,
        stage1_objective=t_star,
        info={"algorithm": algorithm, "window_duals": w, "min_area_total_mbps": x_min_star,
              "fair_totals": bool(fair_totals), "stage1_status": stage1_status},
    )

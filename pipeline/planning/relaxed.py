"""The paper's relaxation-based strategy: the LP relaxation, its rounding, the allocation.

Malandrino et al., Section "UAVs strategies": the binary γ, τ, ρ of eqs. (1)-(10) are
relaxed to [0, 1]; "for every time step, we perform the action associated with the
highest relaxed variable".  Here, for ``model="paths"`` (default):

1. :func:`~pipeline.planning.relaxation.solve_relaxation`: the LP relaxation of the
   whole problem at full size (column generation over flight paths: the master over all
   paths is exactly the flow LP), stage 1 eq. (10), stage 2 a tie-break among its
   optima (``tie_break``: ``"throughput"`` for the objective ``paper``,
   ``"worst-share"`` for ``leximin``; see that module for why).  Its bound U(α, w) at
   the LP's duals is the strategy's ``upper_bound``: valid for the whole problem
   whatever the solver tolerances.
2. :func:`~pipeline.planning.rounding.round_paper`: per-UAV relaxed values dealt from
   the LP's path flows, the highest action per UAV and step, the repairs counted
   (``rounding_repairs``: teleports, battery violations, steps without value); then,
   not the paper's rule, :func:`~pipeline.planning.rounding.repair_uncovered` while a
   servable pair is left where no covered zone can serve it (its moves are counted in
   ``rounding_repairs`` too, ``cover_repair`` in the report).
3. After the last step with a servable pair (the LP's horizon cut), every UAV hovers
   where it is while a site stays in reach and otherwise flies to its closest site and
   recharges (:func:`~pipeline.planning.rounding.tail_plan`): nothing is served there.
4. The allocation stage every strategy ends with
   (:func:`~pipeline.planning.exact.final_allocation` for the build's objective).

``model="missions"`` solves the same LP by column generation over missions between
recharges (:mod:`pipeline.planning.mission_master`); ``model="full"`` solves the same
LP directly with HiGHS (``method``: simplex, ipm, pdlp; small instances and
measurements), ``model="dual"`` is the Lagrangian-dual planner of
:func:`~pipeline.planning.lagrangian.plan_dual` (not the paper's method: the project's
fast planner, run by the ``optimized`` strategy until its own planner lands).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from pipeline.errors import InstanceError, SolverError
from pipeline.planning import highs
from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.exact import PlanResult, final_allocation, relative_gap
from pipeline.planning.flow_model import build_model, dual_multipliers
from pipeline.planning.instance import Instance
from pipeline.planning.lagrangian import lagrangian_bound, plan_dual
from pipeline.planning.network import FlightNetwork, build_network, decompose_flow
from pipeline.planning.relaxation import STAGE2_T_TOL, Relaxation, cut_horizon, solve_relaxation
from pipeline.planning.rounding import fractional_paths, repair_uncovered, round_flow, round_paper, tail_plan
from pipeline.planning.start import start_sites

METHODS = ("choose", "simplex", "ipm", "pdlp")
ROUNDINGS = ("paper", "flow")
MODELS = ("paths", "missions", "full", "dual")


def default_tie_break(objective: Any) -> str:
    """Stage 2 of the LP for the build's objective: ``"worst-share"`` for ``leximin``
    (the next levels' direction), ``"throughput"`` otherwise."""
    return "worst-share" if getattr(objective, "name", None) == "leximin" else "throughput"


def _solve_full_lp(instance: Instance, *, method: str, time_limit_s: float | None, tie_break: str) -> Relaxation:
    """The same LP as :func:`solve_relaxation` (cut horizon, stage 1 eq. 10, stage 2
    total throughput) solved directly over the flow model with HiGHS ``method``."""
    t0 = time.perf_counter()
    cut, K_cut = cut_horizon(instance)
    net = build_network(cut, start_zone=start_sites(instance), horizon_steps=instance.steps)
    model = build_model(cut, network=net)
    build_s = time.perf_counter() - t0
    crossover = False if method == "ipm" else None
    r = highs.solve(model.c, model.A, model.row_lo, model.row_hi, model.col_lo, model.col_hi,
                    solver=method, time_limit_s=time_limit_s, run_crossover=crossover)
    if r.x is None:
        raise SolverError(f"LP relaxation ended without a solution: {r.status}", field="relaxed")
    bound = float("inf")
    if r.row_dual is not None:
        alpha, w = dual_multipliers(model, r.row_dual, cut)
        bound = lagrangian_bound(cut, net, alpha, w)["bound"]
    if not cut.servable().any():
        bound = 0.0
    t_star, x = float(r.objective), r.x
    stage1_s = time.perf_counter() - t0 - build_s
    stage2 = float("nan")
    if tie_break == "throughput" and cut.servable().any():
        col_lo = model.col_lo.copy()
        col_lo[model.t_col] = max(0.0, t_star * (1 - STAGE2_T_TOL))
        c2 = np.zeros_like(model.c)
        lo, hi = model.cols["s"]
        c2[lo:hi] = model.s_T
        r2 = highs.solve(c2, model.A, model.row_lo, model.row_hi, col_lo, model.col_hi,
                         solver=method, time_limit_s=time_limit_s, run_crossover=crossover)
        if r2.x is not None:
            x, stage2 = r2.x, float(r2.objective)
    x_star = np.clip(model.block(x, "arc"), 0.0, None)
    paths = fractional_paths(net, x_star, max_paths=50 * instance.drones)
    gap = relative_gap(t_star, bound)
    return Relaxation(
        instance=cut, network=net, steps_full=instance.steps, paths=paths, x_star=x_star, lp_value=t_star,
        bound=bound, gap=gap, converged=r.optimal, tie_break=tie_break if tie_break == "throughput" else "none",
        stage2_value=stage2, stage2_converged=not np.isnan(stage2),
        seconds={"build": build_s, "stage1": stage1_s, "stage2": time.perf_counter() - t0 - build_s - stage1_s},
        size={"steps_cut": K_cut, **model.size, "algorithm": r.algorithm},
    )


def _check_options(model: str, method: str, rounding: str) -> None:
    for name, value, allowed in (("model", model, MODELS), ("method", method, METHODS),
                                 ("rounding", rounding, ROUNDINGS)):
        if value not in allowed:
            raise InstanceError(f"{name}={value!r}; expected one of {allowed}", field=name)


def plan_relaxed(
    instance: Instance,
    *,
    objective: Any = None,
    time_limit_s: float | None = 600.0,
    model: str = "paths",
    rounding: str = "paper",
    tie_break: str | None = None,
    method: str = "choose",
    lp_share: float = 0.6,
    gap_target: float = 0.05,
) -> PlanResult:
    """The paper's method (module docstring) for the build's ``objective``.

    ``time_limit_s`` covers everything, the allocation included; the LP may use
    ``lp_share`` of it.  ``tie_break`` (default :func:`default_tie_break`) is stage 2
    of the LP.  Returns a :class:`~pipeline.planning.exact.PlanResult` whose
    ``upper_bound`` is the LP relaxation's certified bound (valid for the whole problem)
    and whose ``report`` holds ``rounding_repairs`` and their kinds."""
    _check_options(model, method, rounding)
    t0 = time.perf_counter()
    if model == "dual":
        return _plan_dual_result(instance, build_network(instance), t0, time_limit_s=time_limit_s,
                                 gap_target=gap_target, allocation_time_limit_s=None)
    tb = default_tie_break(objective) if tie_break is None else tie_break
    lp_limit = None if time_limit_s is None else lp_share * time_limit_s
    if model in ("paths", "missions"):
        rel = solve_relaxation(instance, time_limit_s=lp_limit, tie_break=tb,
                               master="mission" if model == "missions" else "path")
    else:
        rel = _solve_full_lp(instance, method=method, time_limit_s=lp_limit, tie_break=tb)
    t1 = time.perf_counter()
    if rounding == "paper":
        plan_cut, rep = round_paper(rel.instance, rel.network, rel.x_star, paths=rel.paths)
        repairs = rep.as_dict()
        # a servable pair the rounded flights cannot serve makes eq. (10) 0: covering repair
        budget = 30.0
        if time_limit_s is not None:
            budget = max(0.5, min(0.1 * time_limit_s, (time_limit_s - (time.perf_counter() - t0)) / 3))
        deadline = time.perf_counter() + budget
        plan_cut, cover = repair_uncovered(rel.instance, rel.network, plan_cut, deadline=deadline)
        repairs["cover_repair"] = cover
        repairs["rounding_repairs"] += cover["moves"]
    else:
        plan_cut = decompose_flow(rel.network, round_flow(rel.network, rel.x_star, instance.drones), instance.drones)
        repairs = {"rounding_repairs": 0}
    plan = tail_plan(instance, plan_cut)
    round_s = time.perf_counter() - t1
    left = None if time_limit_s is None else max(1.0, time_limit_s - (time.perf_counter() - t0))
    alloc = final_allocation(instance, plan, objective, time_limit_s=left)
    ub = rel.bound
    if np.isfinite(ub):
        reason = ""
    elif not np.isfinite(rel.lp_value):
        reason = "no master LP of the relaxation was solved within the time limit: the plan rounds its initial paths"
    else:
        reason = "the LP relaxation gave no duals: no certified bound"
    ub_out = max(ub, alloc.objective) if np.isfinite(ub) else float("nan")
    return PlanResult(
        plan=plan,
        allocation=alloc.allocation,
        objective=alloc.objective,
        upper_bound=ub_out,
        gap=relative_gap(alloc.objective, ub_out) if np.isfinite(ub_out) else float("nan"),
        solve_seconds=time.perf_counter() - t0,
        status="LP optimal" if rel.converged else "LP not converged",
        proven_optimal=False,
        total_throughput_mbps=alloc.total_throughput_mbps,
        levels=[{"level": 1, "value": alloc.objective, "bound": ub_out if np.isfinite(ub_out) else None}],
        bound_reason=reason,
        report={
            "method": f"relaxed-{model}-{rounding}",
            "lp_value": rel.lp_value,
            "lp_bound": rel.bound,
            "lp_gap": rel.gap,
            "lp_converged": rel.converged,
            "tie_break": rel.tie_break,
            "tie_break_value": rel.stage2_value,
            "tie_break_converged": rel.stage2_converged,
            "lp_seconds": rel.seconds["stage1"] + rel.seconds["stage2"],
            "lp_build_seconds": rel.seconds["build"],
            "size": rel.size,
            "rounding": rounding,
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

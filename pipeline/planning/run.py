"""Run the chosen strategies on one instance and turn them into contract tables.

Contract 2's strategies (:data:`STRATEGIES`): ``exact`` (the MILP, eqs. 1-10),
``relaxed`` (the paper's method: LP relaxation, its rounding, then the allocation),
``baseline`` (the paper's least-recently-visited rule), ``optimized`` (the project's
planner) and ``stay`` (the reference: every UAV at its start site).  Every one ends with
the same allocation stage for the build's objective
(:func:`pipeline.planning.objectives.allocate`), so that comparisons are about flights.
A strategy is one entry of :data:`PLANNERS`: a function
``(instance, *, objective, time_limit_s, workers) -> PlanResult`` (``workers``: the LPs it
may solve side by side, ``"auto"`` or an int; only ``optimized`` solves more than one).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.errors import InstanceError, SolverError
from pipeline.planning.instance import Allocation, Instance, Plan
from pipeline.planning.objectives import Objective
from pipeline.planning.result import PlanResult

log = logging.getLogger("uavcover")
#: ``workers`` of a planner: ``"auto"`` (:func:`~pipeline.planning.workers.resolve_workers`) or an int ≥ 1
Workers = int | str


def _exact(instance: Instance, *, objective: Objective, time_limit_s: float, workers: Workers = 1
           ) -> PlanResult:
    from pipeline.planning.exact import plan_exact

    return plan_exact(instance, objective=objective, time_limit_s=time_limit_s)


def _relaxed(instance: Instance, *, objective: Objective, time_limit_s: float, workers: Workers = 1
             ) -> PlanResult:
    from pipeline.planning.relaxed import plan_relaxed

    return plan_relaxed(instance, objective=objective, time_limit_s=time_limit_s, model="paths")


def _baseline(instance: Instance, *, objective: Objective, time_limit_s: float, workers: Workers = 1
              ) -> PlanResult:
    from pipeline.planning.baseline import plan_baseline

    return plan_baseline(instance, objective=objective, time_limit_s=time_limit_s)


def _optimized(instance: Instance, *, objective: Objective, time_limit_s: float, workers: Workers = "auto"
               ) -> PlanResult:
    """Ours (issue 19): column generation + restricted-master MILP (pipeline/planning/optimized.py)."""
    from pipeline.planning.optimized import plan_optimized

    return plan_optimized(instance, objective=objective, time_limit_s=time_limit_s, workers=workers)


def _stay(instance: Instance, *, objective: Objective, time_limit_s: float, workers: Workers = 1
          ) -> PlanResult:
    from pipeline.planning.stay import plan_stay

    return plan_stay(instance, objective=objective, time_limit_s=time_limit_s)


#: strategy name -> planner ``(instance, *, objective, time_limit_s, workers) -> PlanResult``
#: (contract 2's names; registering a planner is one line here)
PLANNERS: dict[str, Callable[..., PlanResult]] = {
    "exact": _exact,
    "relaxed": _relaxed,
    "baseline": _baseline,
    "optimized": _optimized,
    "stay": _stay,
}
STRATEGIES = tuple(PLANNERS)
#: the strategies a build runs when its settings name none
DEFAULT_STRATEGIES = ("optimized", "relaxed", "baseline", "stay")
#: the keys of a leximin level in the report (``gap``/``bound_reason``: a planner's certified
#: level bound, :mod:`pipeline.planning.level_bounds`)
LEVEL_KEYS = ("level", "value", "bound", "gap", "bound_reason", "pairs", "rule")


def _plan_or_fallback(instance: Instance, name: str, objective: Objective, time_limit_s: float,
                      workers: Workers = "auto") -> PlanResult:
    """The strategy's result; when its solver ends without any plan (a MILP stopped by the
    time limit before its first incumbent: :class:`SolverError`), the ``stay`` plan
    instead (feasible by construction), its status and ``bound_reason`` saying so, so that
    minutes of planning never end in a crash that loses the build.  Bad input
    (:class:`InstanceError`) still raises."""
    t0 = time.perf_counter()
    try:
        return PLANNERS[name](instance, objective=objective, time_limit_s=time_limit_s, workers=workers)
    except SolverError as exc:
        from pipeline.planning.stay import plan_stay

        log.warning("strategy %s found no plan (%s): reporting the stay plan instead", name, exc)
        left = max(time_limit_s - (time.perf_counter() - t0), 10.0)
        res = plan_stay(instance, objective=objective, time_limit_s=left)
        res.status = f"no plan: {exc}"
        res.solve_seconds = time.perf_counter() - t0
        res.bound_reason = f"{name} found no plan within its limit ({exc}): the stay plan is reported instead"
        res.report["fallback"] = {"strategy": name, "error": str(exc), "plan": "stay"}
        return res


def check_strategy(name: str) -> None:
    """Raise :class:`InstanceError` (one line naming contract 2's strategies) for an unknown name."""
    if name not in PLANNERS:
        raise InstanceError(f"unknown strategy {name!r}; expected one of {list(STRATEGIES)}", field="strategy")


@dataclass
class StrategyOutcome:
    name: str
    plan: Plan
    allocation: Allocation
    extra: dict[str, float]
    report: dict[str, Any] = field(default_factory=dict)


@dataclass
class PlanningTables:
    plans: pd.DataFrame
    allocation: pd.DataFrame
    service: pd.DataFrame
    metrics: pd.DataFrame
    mission_lengths: pd.DataFrame
    figures: dict[str, Any]
    outcomes: list[StrategyOutcome]


def _through_the_objective(instance: Instance, res: PlanResult, objective: Objective, left_s: float
                           ) -> PlanResult:
    """The result with its allocation from :func:`~pipeline.planning.objectives.allocate`
    for ``objective``: a planner whose allocation came from elsewhere (its own LP) is
    re-allocated on its flights, so that every strategy's shares follow the build's
    objective.  Its bound (on eq. 10 over all plans) stays; the gap is recomputed."""
    from pipeline.planning.objectives import allocate
    from pipeline.planning.result import relative_gap

    info = res.allocation.info
    if info.get("objective") == objective.name and info.get("alpha") == float(objective.alpha):
        return res
    alloc = allocate(instance, res.plan, objective, time_limit_s=max(left_s, 10.0))
    res.allocation, res.objective = alloc.allocation, alloc.objective
    res.total_throughput_mbps = alloc.total_throughput_mbps
    res.solve_seconds += alloc.solve_seconds
    if res.upper_bound is not None and np.isfinite(res.upper_bound):
        res.upper_bound = max(float(res.upper_bound), alloc.objective)
        res.gap = relative_gap(alloc.objective, res.upper_bound)
    res.report["reallocated_for_objective"] = objective.name
    return res


def run_strategy(
    instance: Instance, name: str, *, objective: Objective | None = None, time_limit_s: float = 600.0,
    workers: Workers = "auto",
) -> StrategyOutcome:
    """Plan ``instance`` with one strategy for ``objective`` (default leximin); the
    result is feasible by construction.  An unknown bound is left out of ``extra``
    (never a non-finite metric) and ``report["bound_reason"]`` says why."""
    check_strategy(name)
    objective = Objective() if objective is None else objective
    t0 = time.perf_counter()
    res = _plan_or_fallback(instance, name, objective, time_limit_s, workers)
    res = _through_the_objective(instance, res, objective, time_limit_s - (time.perf_counter() - t0))
    extra: dict[str, float] = {"solve_seconds": float(res.solve_seconds)}
    report: dict[str, Any] = {"status": res.status, **res.report}
    ub = res.upper_bound
    if ub is not None and np.isfinite(ub) and np.isfinite(res.gap):
        extra.update(upper_bound=float(ub), gap=float(res.gap))
    else:
        report["bound_reason"] = res.bound_reason or f"{name} returned no finite bound"
    if name == "relaxed" and "rounding_repairs" in res.report:  # contract 2: the rounding's repairs
        extra["rounding_repairs"] = float(res.report["rounding_repairs"])
    info = res.allocation.info
    # the planner's levels when it certified them (``gap`` per level: optimized), else the allocation's
    levels = res.levels if any("gap" in lv for lv in res.levels) else info.get("levels", [])
    report["allocation"] = {k: v for k, v in info.items() if k != "levels"}
    report["levels"] = [{k: v for k, v in lv.items() if k in LEVEL_KEYS} for lv in levels]
    return StrategyOutcome(name, res.plan, res.allocation, extra, report)


def run_strategies(
    instance: Instance,
    strategies: Sequence[str],
    *,
    objective: Objective | None = None,
    time_limit_s: float = 600.0,
    workers: Workers = "auto",
) -> PlanningTables:
    """Run each strategy for ``objective`` (default leximin; ``time_limit_s`` per
    strategy, allocation included; ``workers``: LPs side by side, ``planning.workers``) and
    build the ``plans``, ``allocation``, ``service``, ``metrics`` tables.  ``figures[name]``
    holds the strategy's headline figures, its levels, when it has no bound,
    ``bound_reason``, and for ``optimized`` the ``workers`` it used."""
    from pipeline.planning.metrics import mission_lengths, service_table, strategy_metrics

    seen: list[str] = []
    for s in strategies:
        check_strategy(s)
        if s not in seen:
            seen.append(s)
    outcomes = []
    plans, allocs, services, metrics, missions = [], [], [], [], []
    figures: dict[str, Any] = {}
    for name in seen:
        t0 = time.perf_counter()
        out = run_strategy(instance, name, objective=objective, time_limit_s=time_limit_s, workers=workers)
        outcomes.append(out)
        plans.append(out.plan.to_frame(name))
        allocs.append(out.allocation.to_frame(name))
        services.append(service_table(instance, out.allocation, name))
        m = strategy_metrics(instance, out.plan, out.allocation, strategy=name, extra=out.extra)
        metrics.append(m)
        missions.append(mission_lengths(out.plan, strategy=name))
        vals = dict(zip(m["metric"], m["value"], strict=True))
        figures[name] = {
            "objective_mbps": vals.get("min_avg_per_vehicle_mbps"),
            "jain_index": vals.get("jain_index"),
            "mean_total_throughput_mbps": vals.get("mean_total_throughput_mbps"),
            "upper_bound": vals.get("upper_bound"),
            "gap": vals.get("gap"),
            "mubar_p10_mbps": vals.get("mubar_p10_mbps"),
            "mubar_p50_mbps": vals.get("mubar_p50_mbps"),
            "leximin_levels": vals.get("leximin_levels"),
            "levels": out.report.get("levels", []),
            "allocation": out.report.get("allocation", {}),
            "wall_s": time.perf_counter() - t0,
        }
        if "bound_reason" in out.report:
            figures[name]["bound_reason"] = out.report["bound_reason"]
        if "workers" in out.report:  # the LPs it solved side by side (``workers`` resolved)
            figures[name]["workers"] = int(out.report["workers"])
        log.info("strategy %s: %s", name, figures[name])

    def cat(frames: list[pd.DataFrame]) -> pd.DataFrame:
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()

    return PlanningTables(
        plans=cat(plans),
        allocation=cat(allocs),
        service=cat(services),
        metrics=cat(metrics),
        mission_lengths=cat(missions),
        figures=figures,
        outcomes=outcomes,
    )

"""Run the chosen strategies on one instance and turn them into contract tables.

``exact`` (the MILP, eqs. 1-10), ``relaxed`` (the paper's method: LP relaxation, a
feasible integral plan, then the spectrum LP) and ``baseline`` (least-recently-visited
flights; its spectrum is shared by the same allocation LP as the others, so that the
comparison is about flights).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.errors import InstanceError
from pipeline.planning.instance import Allocation, Instance, Plan

log = logging.getLogger("uavcover")

STRATEGIES = ("exact", "relaxed", "baseline", "optimized")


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


def run_strategy(instance: Instance, name: str, *, time_limit_s: float = 600.0) -> StrategyOutcome:
    """Plan ``instance`` with one strategy; the result is feasible by construction."""
    if name == "baseline":
        from pipeline.planning.baseline import plan_baseline

        res = plan_baseline(instance, time_limit_s=time_limit_s)
    elif name in ("relaxed", "optimized"):  # optimized: the dual planner until its own lands
        from pipeline.planning.relaxed import plan_relaxed

        res = plan_relaxed(instance, time_limit_s=time_limit_s, model="paths" if name == "relaxed" else "dual")
    elif name == "exact":
        from pipeline.planning.exact import plan_exact

        res = plan_exact(instance, time_limit_s=time_limit_s)
    else:
        raise InstanceError(f"unknown strategy {name!r}; expected one of {list(STRATEGIES)}", field="strategy")
    extra = {"solve_seconds": res.solve_seconds}
    if np.isfinite(res.upper_bound):  # an unknown bound is left out of the metrics
        extra.update(upper_bound=res.upper_bound, gap=res.gap)
    if "rounding_repairs" in res.report:  # contract 2: relaxed reports its rounding's repairs
        extra["rounding_repairs"] = float(res.report["rounding_repairs"])
    return StrategyOutcome(name, res.plan, res.allocation, extra, {"status": res.status, **res.report})


def run_strategies(
    instance: Instance, strategies: Sequence[str], *, time_limit_s: float = 600.0
) -> PlanningTables:
    """Run each strategy and build the ``plans``, ``allocation``, ``service``, ``metrics`` tables."""
    from pipeline.planning.metrics import mission_lengths, service_table, strategy_metrics

    seen: list[str] = []
    for s in strategies:
        if s not in STRATEGIES:
            raise InstanceError(f"unknown strategy {s!r}; expected one of {list(STRATEGIES)}", field="strategy")
        if s not in seen:
            seen.append(s)
    outcomes = []
    plans, allocs, services, metrics, missions = [], [], [], [], []
    figures: dict[str, Any] = {}
    for name in seen:
        t0 = time.perf_counter()
        out = run_strategy(instance, name, time_limit_s=time_limit_s)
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
            "wall_s": time.perf_counter() - t0,
        }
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

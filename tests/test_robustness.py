"""Every strategy on the edge cases nobody tunes for (issue 19: "never a crash after minutes").

The cheapest cases of ``benchmarks/sweep_robustness.py`` (which runs the rest, at the
paper's size): no servable pair (no vehicle at all; vehicles only where no usable zone
has T > 0), a fleet of 1, a battery B longer than the horizon, one step, and a horizon
shorter than H (refused in one line before anything is planned).  Each strategy, for
each objective, must return a plan the independent checker (tests/plan_checker.py)
accepts, metrics that pass the contract's schema, a bound that is finite or absent with
a reason, never below eq. (10)'s value; and where no pair is servable eq. (10) is NaN.
"""

from __future__ import annotations

import numpy as np
import pytest
from instances import checker_problems, small

from pipeline.errors import InstanceError
from pipeline.planning.instance import Instance
from pipeline.planning.objectives import Objective
from pipeline.planning.run import STRATEGIES, run_strategies
from schemas.validate import validate

OBJECTIVES = ("leximin", "paper", "alpha-fair")


def _replace(inst: Instance, **kw) -> Instance:
    args = dict(T_mbps=inst.T_mbps, N=inst.N, is_recharge=inst.is_recharge, links=inst.links, drones=inst.drones,
                battery_steps=inst.battery_steps, window_steps=inst.window_steps)
    args.update(kw)
    return Instance(**args)


def no_vehicles() -> Instance:
    inst = small(0)
    return _replace(inst, N=np.zeros_like(inst.N))


def unreachable_service() -> Instance:
    """B = 2: only the sites are usable (2·e + 1 ≤ 2), and T = 0 at the sites."""
    inst = small(1, battery_steps=2)
    T = inst.T_mbps.copy()
    T[:, inst.is_recharge] = 0.0
    return _replace(inst, T_mbps=T)


CASES = {
    "no-vehicles": no_vehicles,
    "no-usable-zone": unreachable_service,
    "fleet-of-1": lambda: small(1, drones=1),
    "B>K": lambda: small(2, battery_steps=15),
    "one-step": lambda: small(5, steps=1, window_steps=1),
}


def _run(inst: Instance, strategy: str, objective: str):
    res = run_strategies(inst, [strategy], objective=Objective(objective), time_limit_s=3.0)
    for table in ("plans", "allocation", "service", "metrics"):
        validate(table, getattr(res, table))  # e.g. no infinite metric (the schema refuses it at publish)
    out = res.outcomes[0]
    vals = dict(zip(res.metrics["metric"].astype(str), res.metrics["value"].astype(float)))
    assert not np.isinf(list(vals.values())).any()
    extra = {k: vals[k] for k in ("upper_bound", "gap", "solve_seconds", "rounding_repairs") if k in vals}
    assert checker_problems(inst, out.plan, out.allocation, strategy, extra=extra) == []
    if "upper_bound" in vals:
        value = vals["min_avg_per_vehicle_mbps"]
        assert np.isnan(value) or vals["upper_bound"] >= value * (1 - 1e-6)
    else:
        assert out.report["bound_reason"]
    return vals, out


@pytest.mark.parametrize("objective", OBJECTIVES)
@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("case", ["no-vehicles", "no-usable-zone"])
def test_no_servable_pair(case: str, strategy: str, objective: str) -> None:
    inst = CASES[case]()
    assert not inst.servable().any()
    vals, _ = _run(inst, strategy, objective)
    # eq. (10) over no pair: NaN, and so are the μ̄ percentiles; nothing is served, nothing unservable hidden
    assert np.isnan(vals["min_avg_per_vehicle_mbps"]) and np.isnan(vals["mubar_p10_mbps"])
    assert vals["unservable_pairs"] == float(np.count_nonzero(inst.N > 0))


#: exact runs to its time limit on these (its leximin levels): in the slow suite
_SLOW_EXACT = [pytest.param(s, marks=pytest.mark.slow) if s == "exact" else s for s in STRATEGIES]


@pytest.mark.parametrize("objective", OBJECTIVES)
@pytest.mark.parametrize("strategy", _SLOW_EXACT)
@pytest.mark.parametrize("case", ["fleet-of-1", "B>K"])
def test_small_edge_cases_plan_and_check(case: str, strategy: str, objective: str) -> None:
    inst = CASES[case]()
    assert inst.servable().any()
    vals, _ = _run(inst, strategy, objective)
    assert vals["min_avg_per_vehicle_mbps"] >= 0.0


@pytest.mark.parametrize("objective", OBJECTIVES)
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_one_step_every_strategy_covers_the_sites(strategy: str, objective: str) -> None:
    """K = 1: the best a UAV can do is cover its own site at step 0 (a travel or a recharge
    covers nothing), which is exactly ``stay``'s plan: every strategy reaches its value."""
    inst = CASES["one-step"]()
    vals, _ = _run(inst, strategy, objective)
    ref, _ = _run(inst, "stay", objective)
    assert vals["min_avg_per_vehicle_mbps"] == pytest.approx(ref["min_avg_per_vehicle_mbps"], rel=1e-6)


def test_horizon_shorter_than_h_is_refused_in_one_line() -> None:
    with pytest.raises(InstanceError, match=r"H = 12 must be in 1\.\.K = 10"):
        small(3, window_steps=12)


def test_exact_stopped_before_any_plan_reports_the_stay_plan() -> None:
    """At a time limit too short for the leximin MILPs' first incumbent, ``exact`` does
    not crash (a whole build lost): the stay plan is reported, checked, without a bound
    and with the reason; with a level certified, its bound is finite (never +inf)."""
    from pipeline.planning.run import run_strategy

    inst = small(6, window_steps=1)
    out = run_strategy(inst, "exact", objective=Objective("leximin"), time_limit_s=0.05)
    assert checker_problems(inst, out.plan, out.allocation, "exact", extra=out.extra) == []
    if "fallback" in out.report:
        assert "upper_bound" not in out.extra and "stay plan" in out.report["bound_reason"]
        assert out.report["status"].startswith("no plan")
    elif "upper_bound" not in out.extra:
        assert "leximin level 1" in out.report["bound_reason"]


def test_relaxed_repairs_a_rounding_that_leaves_pairs_unservable() -> None:
    """H = 1 (every step with vehicles must be covered) with one UAV at each of two sites,
    B = 4: the paper's highest-variable rule has both UAVs recharge at steps 4 and 9, so
    no zone is covered there and eq. (10) is 0 although the LP's value is 1.92; the
    covering repair re-times one UAV's recharges.  The result is at most the exact
    optimum, 1.069923 (``plan_exact(..., objective=Objective("paper"))``, proven to 1e-7;
    too slow to re-solve here)."""
    from pipeline.planning.relaxed import plan_relaxed

    inst = small(6, window_steps=1)
    res = plan_relaxed(inst, objective=Objective("paper"), time_limit_s=10)
    cover = res.report["cover_repair"]
    assert cover["zeros_before"] > 0 and cover["zeros_after"] == 0 and cover["moves"] >= 1
    assert res.report["rounding_repairs"] >= cover["moves"]
    steps_covered = (res.plan.action == 0).any(axis=0)
    assert steps_covered.all()
    assert 0 < res.objective <= 1.069923
    assert checker_problems(inst, res.plan, res.allocation, "relaxed") == []


@pytest.mark.parametrize("objective", ["leximin", "paper"])  # the two MILP paths
def test_exact_leaves_the_allocation_part_of_its_limit(objective: str, monkeypatch) -> None:
    """exact's MILP may use MILP_SHARE of the limit and the allocation stage gets what is
    left (it was called without a limit: 14.8 s for a 10 s run, H = 1, alpha-fair)."""
    from pipeline.planning import exact

    seen: list[float | None] = []
    real = exact.final_allocation

    def spy(instance, plan, obj=None, *, time_limit_s=None):
        seen.append(time_limit_s)
        return real(instance, plan, obj, time_limit_s=time_limit_s)

    monkeypatch.setattr(exact, "final_allocation", spy)
    exact.plan_exact(small(0), objective=Objective(objective), time_limit_s=2.0)
    assert len(seen) == 1 and seen[0] is not None and 0 < seen[0] <= 2.0

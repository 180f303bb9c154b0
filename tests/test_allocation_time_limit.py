"""The allocation stage under a time limit (a time limit is a promise): whatever the
limit, every objective returns a valid allocation (eqs. 6-7: Σ_a s(a,k,z) ≤ min(1,
c(k,z)), shares only where T > 0) whose levels are certified, never an exception.

The fallback chain of the leximin allocation (warm levels so far → the paper's eq. (10)
LP → the equal split) is tested link by link; the results are checked against
tests/reference.py (eq. 10 in plain loops) and the independent contract check of
tests/instances.py, never against the seconds a run took.
"""

from __future__ import annotations

import numpy as np
import pytest
from instances import contract_violations, reference_objective, small

from pipeline.errors import SolverError
from pipeline.planning import objectives
from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.allocation_lp import build_allocation_lp, plan_capacity
from pipeline.planning.leximin import LeximinRun, leximin_shares_warm
from pipeline.planning.objectives import Objective, allocate
from pipeline.planning.optimized import plan_optimized
from pipeline.planning.stay import stay_plan


def medium():
    """Big enough that one allocation LP takes longer than a microsecond."""
    return small(4, n_areas=40, n_zones=12, n_sites=3, steps=30, drones=4, battery_steps=6, window_steps=5)


@pytest.mark.parametrize("name", ["leximin", "paper", "alpha-fair"])
def test_a_tiny_time_limit_still_gives_a_valid_allocation(name: str) -> None:
    inst = medium()
    plan = stay_plan(inst)
    res = allocate(inst, plan, Objective(name), time_limit_s=1e-4)
    assert contract_violations(inst, plan, res.allocation) == []
    assert res.objective == pytest.approx(reference_objective(inst, res.allocation), rel=1e-9, abs=1e-12)
    # never below the equal split (the last link of every fallback chain)
    split = build_allocation_lp(inst, plan_capacity(inst, plan)).equal_split()
    assert res.objective >= reference_objective(inst, split) * (1 - 1e-9)
    # what is certified is certified: a level value is eq. (10)'s optimum or a later level
    # of these flights, never above the untimed run's
    full = allocate(inst, plan, Objective(name))
    for got, want in zip(res.levels, full.levels, strict=False):
        if got.get("rule") != "paper fallback" and got["value"] > 0:
            assert got["value"] == pytest.approx(want["value"], rel=1e-6)


def test_truncated_warm_levels_are_a_prefix_of_the_complete_run() -> None:
    inst = medium()
    model = build_allocation_lp(inst, plan_capacity(inst, stay_plan(inst)))
    full = leximin_shares_warm(model)
    assert full.complete and len(full.levels) >= 3
    for limit in (1e-4, 0.5 * full.seconds, 0.8 * full.seconds):
        run = leximin_shares_warm(model, time_limit_s=limit)
        got = [lv["value"] for lv in run.levels]
        want = [lv["value"] for lv in full.levels[: len(got)]]
        assert got == pytest.approx(want, rel=1e-6, abs=1e-12)
        if run.x is not None:  # the shares kept meet eqs. (6)-(7) and every certified level
            alloc = model.shares(run.x)
            plan = stay_plan(inst)
            assert contract_violations(inst, plan, alloc) == []
            fixed = ~np.isnan(run.fixed_value)
            mub = model.pair_mubar(model.exact_point(model.feasible_shares(run.x)))
            assert (mub[fixed] >= run.fixed_value[fixed] * (1 - 1e-6) - 1e-9).all()


def test_first_level_not_solved_falls_back_to_the_paper_allocation(monkeypatch) -> None:
    inst = medium()
    plan = stay_plan(inst)

    def no_level(model, **kwargs):
        return LeximinRun(x=None, status="first level LP: Time limit reached")

    monkeypatch.setattr(objectives, "leximin_shares_warm", no_level)
    res = allocate(inst, plan, Objective("leximin"), time_limit_s=60.0)
    paper = allocate_spectrum(inst, plan, lexicographic=False)
    assert res.info["algorithm"] == "paper-fallback"
    assert contract_violations(inst, plan, res.allocation) == []
    # the paper's LP is eq. (10)'s optimum on these flights: its one certified level
    assert res.objective == pytest.approx(paper.stage1_objective, rel=1e-6)
    assert res.objective == pytest.approx(reference_objective(inst, res.allocation), rel=1e-9)
    assert [lv["value"] for lv in res.levels] == pytest.approx([paper.stage1_objective], rel=1e-9)


def test_no_lp_solved_falls_back_to_the_equal_split(monkeypatch) -> None:
    inst = medium()
    plan = stay_plan(inst)

    def no_level(model, **kwargs):
        return LeximinRun(x=None, status="first level LP: Time limit reached")

    def out_of_time(*args, **kwargs):
        raise SolverError("allocation LP: Time limit reached", field="allocation")

    monkeypatch.setattr(objectives, "leximin_shares_warm", no_level)
    monkeypatch.setattr(objectives, "allocate_spectrum", out_of_time)
    res = allocate(inst, plan, Objective("leximin"), time_limit_s=60.0)
    assert res.status.endswith("equal split")
    assert contract_violations(inst, plan, res.allocation) == []
    # every covered (k,z) hands out its whole capacity, equally, over its share columns
    cov = np.minimum(1.0, plan.coverage_count(inst.n_zones))
    tot = np.zeros(cov.shape)
    np.add.at(tot, (res.allocation.step, res.allocation.zone), res.allocation.share)
    usable = np.zeros(cov.shape, dtype=bool)
    usable[res.allocation.step, res.allocation.zone] = True
    assert np.allclose(tot[usable], cov[usable])
    assert res.objective == pytest.approx(reference_objective(inst, res.allocation), rel=1e-9)
    assert res.levels == []  # nothing certified


def test_optimized_with_a_tiny_time_limit_returns_a_valid_plan_and_allocation() -> None:
    inst = medium()
    res = plan_optimized(inst, objective=Objective("leximin"), time_limit_s=0.5)
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert res.objective == pytest.approx(reference_objective(inst, res.allocation), rel=1e-9, abs=1e-12)

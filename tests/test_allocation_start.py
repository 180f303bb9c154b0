"""The allocation stage started from an eq. (10) optimum the planner solved already.

``optimized``'s scorer solves the allocation LP of every candidate flights; the final
allocation of the chosen flights is the same LP.  An :class:`LpStart` carries that
optimum: the warm leximin levels begin from its crossover basis, the interior levels read
the first level's pairs off it.  The leximin vector must not change (checked against
tests/leximin_check.py's textbook filling, independent of the planner), and the LP is
used only where it is the same LP.
"""

from __future__ import annotations

import numpy as np
import pytest
from instances import RADIOS, leximin_filling, small

from pipeline.planning import highs
from pipeline.planning.allocation_lp import LpStart, build_allocation_lp, plan_capacity
from pipeline.planning.instance import Instance
from pipeline.planning.leximin import leximin_shares, leximin_shares_warm
from pipeline.planning.objectives import Objective, allocate
from pipeline.planning.stay import stay_plan


def _start(inst: Instance, plan, solver: str) -> LpStart:
    """Eq. (10)'s optimum of the flights as the scorer solves it (its own LP object)."""
    lp = build_allocation_lp(inst, plan_capacity(inst, plan))
    kw = {"run_crossover": False} if solver == "ipm" else {}
    r = highs.solve(lp.c, lp.A, lp.row_lo, lp.row_hi, lp.col_lo, lp.col_hi, solver=solver, **kw)
    assert r.optimal and r.x is not None and r.row_dual is not None and r.col_dual is not None
    return LpStart(lp=lp, x=r.x, row_dual=r.row_dual, col_dual=r.col_dual, source=f"test {solver}")


@pytest.mark.parametrize("seed", [0, 2, 3])
@pytest.mark.parametrize("solver", ["ipm", "simplex"])
def test_warm_levels_from_a_start_give_the_filling(seed: int, solver: str) -> None:
    """From the crossover basis of an interior or a vertex optimum, the warm levels reach
    the same leximin vector as the textbook filling; the first LP starts from that basis
    (no more simplex iterations than a cold first LP)."""
    inst = small(seed, radio=RADIOS["decay"])
    plan = stay_plan(inst)
    model = build_allocation_lp(inst, plan_capacity(inst, plan))
    start = _start(inst, plan, solver)
    run = leximin_shares_warm(model, start=start)
    assert run.start is not None and run.start["used"] and run.start["basis"]
    assert run.complete
    want = leximin_filling(inst, plan)
    assert np.allclose(np.sort(run.fixed_value), want, rtol=1e-5, atol=1e-9)
    cold = leximin_shares_warm(model)
    assert cold.start is None
    assert np.allclose(np.sort(cold.fixed_value), np.sort(run.fixed_value), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 3])
def test_interior_levels_read_the_first_level_off_an_interior_start(seed: int) -> None:
    """The interior levels given an interior optimum solve no LP for the first level's
    value (one interior-point LP fewer), fix the same pairs there after the saturation
    test, and end with the same leximin vector as without the start."""
    inst = small(seed, radio=RADIOS["decay"])
    plan = stay_plan(inst)
    model = build_allocation_lp(inst, plan_capacity(inst, plan))
    run = leximin_shares(model, start=_start(inst, plan, "ipm"))
    cold = leximin_shares(model)
    assert run.start is not None and run.start["used"]
    assert run.levels[0]["rule"] == "start+verified"
    assert run.levels[0]["value"] == pytest.approx(cold.levels[0]["value"], rel=1e-6)
    first_pairs = np.flatnonzero(run.fixed_level == 1)
    assert np.array_equal(first_pairs, np.flatnonzero(cold.fixed_level == 1))
    if cold.complete and run.complete:
        assert np.allclose(np.sort(run.fixed_value), np.sort(cold.fixed_value), rtol=1e-6, atol=1e-9)
        assert run.lps <= cold.lps - 1


def test_a_start_of_another_lp_is_not_used_and_changes_nothing() -> None:
    """A start whose LP differs from the allocation's (other flights: another capacity)
    is left out, and the allocation is the one without a start; the same LP rebuilt fits."""
    inst = small(0, radio=RADIOS["decay"])
    plan = stay_plan(inst)
    start = _start(inst, plan, "ipm")
    assert start.fits(build_allocation_lp(inst, plan_capacity(inst, plan)))
    other_cap = plan_capacity(inst, plan).copy()
    other_cap[other_cap > 0] *= 0.5
    other = build_allocation_lp(inst, other_cap)
    assert not start.fits(other)
    bare = allocate(inst, plan, Objective("leximin"))
    half = LpStart(lp=other, x=np.zeros(other.A.shape[1]), row_dual=np.zeros(other.A.shape[0]),
                   col_dual=np.zeros(other.A.shape[1]), source="other flights")
    res = allocate(inst, plan, Objective("leximin"), start=half)
    assert res.info["start"] == {"source": "other flights", "basis": False, "seconds": 0.0, "used": False}
    assert res.objective == pytest.approx(bare.objective, rel=1e-9)
    seeded = allocate(inst, plan, Objective("leximin"), start=start)
    assert seeded.info["start"]["used"] and seeded.info["start"]["basis"]
    assert seeded.objective == pytest.approx(bare.objective, rel=1e-6)


def test_interior_levels_with_no_time_for_an_lp_keep_the_starts_first_level() -> None:
    """When the start's LP took longer than the time left, the interior levels solve no
    LP at all (neither the saturation test nor the tie-break, which could not finish):
    the first level is the start's value and shares."""
    inst = small(2, radio=RADIOS["decay"])
    plan = stay_plan(inst)
    model = build_allocation_lp(inst, plan_capacity(inst, plan))
    start = _start(inst, plan, "ipm")
    start.seconds = 1e4  # what the start's LP is taken to have cost
    run = leximin_shares(model, start=start, time_limit_s=5.0)
    assert run.lps == 0
    assert run.x is not None and len(run.levels) == 1
    assert run.levels[0]["value"] == pytest.approx(float(start.x[model.t_col]), rel=1e-9)
    assert "no time for the tie-break" in run.status
    want = leximin_filling(inst, plan)
    assert min(model.pair_mubar(model.exact_point(model.feasible_shares(run.x)))) == pytest.approx(want[0], rel=1e-5)


def test_no_level_lp_in_time_but_a_start_gives_its_first_level(monkeypatch) -> None:
    """The warm levels' first LP cut by the limit (no shares) with a start of this LP: the
    allocation is the start's optimum, level 1 certified at eq. (10)'s value, instead of the
    paper LP or the equal split of the no-start fallback."""
    from pipeline.planning import objectives
    from pipeline.planning.leximin import LeximinRun

    inst = small(3, radio=RADIOS["decay"])
    plan = stay_plan(inst)
    start = _start(inst, plan, "simplex")

    def cut(model, *, time_limit_s=None, start=None, **kw):
        used = None if start is None else {"source": start.source, "basis": False, "seconds": 0.0, "used": True}
        return LeximinRun(x=None, status="first level LP: Time limit reached", start=used)

    monkeypatch.setattr(objectives, "leximin_shares_warm", cut)
    res = allocate(inst, plan, Objective("leximin"), start=start, time_limit_s=1.0)
    want = leximin_filling(inst, plan)
    assert res.info["algorithm"] == "start"
    assert res.levels[0]["value"] == pytest.approx(want[0], rel=1e-6)
    assert res.objective == pytest.approx(want[0], rel=1e-6)
    bare = allocate(inst, plan, Objective("leximin"), time_limit_s=1.0)  # without it: the no-start fallback
    assert bare.info["algorithm"] in ("equal-split", "paper-fallback")


def test_optimized_starts_its_final_allocation_from_the_scorers_lp() -> None:
    """``optimized`` (leximin) hands the final allocation the scorer's optimum of the
    chosen flights: the report says it was used, and the plan's level 1 is that LP's."""
    from pipeline.planning.optimized import plan_optimized

    inst = small(0, n_areas=30, n_zones=16, n_sites=3, steps=40, drones=5, battery_steps=8, window_steps=6)
    res = plan_optimized(inst, objective=Objective("leximin"), time_limit_s=15)
    st = res.report["allocation_start"]
    assert st is not None and st["used"] and st["source"].startswith("the scorer's")
    if not res.report["floor"]["returned"]:
        assert st["basis"]  # warm levels (below 10,000 pairs): a crossover basis


def test_with_interior_levels_optimized_holds_back_only_the_allocations_overhead(monkeypatch) -> None:
    """From LEXIMIN_INTERIOR_MIN_PAIRS pairs (here every instance: the threshold set to 1)
    the final allocation reads its first level off the scorer's start, so ``optimized``
    keeps only the allocation's overhead back for it; the plan's eq. (10) is that start's
    value, certified as leximin's level 1, and the plan passes the contract."""
    from instances import contract_violations, reference_objective

    from pipeline.planning import objectives, optimized

    monkeypatch.setattr(objectives, "LEXIMIN_INTERIOR_MIN_PAIRS", 1)
    monkeypatch.setattr(optimized, "LEXIMIN_INTERIOR_MIN_PAIRS", 1)
    inst = small(4, n_areas=30, n_zones=16, n_sites=3, steps=40, drones=5, battery_steps=8, window_steps=6)
    reserves: list[float] = []
    orig = optimized._State.need_allocation

    def spy(self, lp_seconds):
        orig(self, lp_seconds)
        reserves.append(self.reserve)

    monkeypatch.setattr(optimized._State, "need_allocation", spy)
    res = optimized.plan_optimized(inst, objective=Objective("leximin"), time_limit_s=15)
    overhead = optimized.ALLOC_OVERHEAD_S + optimized.ALLOC_OVERHEAD_SHARE * 15
    assert reserves and all(r == pytest.approx(overhead) for r in reserves)
    if not res.report["floor"]["returned"]:
        assert res.report["allocation_start"]["used"]
    assert res.levels[0]["value"] == pytest.approx(res.objective, rel=1e-12)
    assert reference_objective(inst, res.allocation) == pytest.approx(res.objective, rel=1e-6, abs=1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []


@pytest.mark.parametrize("start_only", [True, False])
def test_the_local_search_needs_one_lp_of_time_when_the_allocation_reads_the_start(monkeypatch,
                                                                                  start_only: bool) -> None:
    """With 100 s left and a 60 s LP per move, the local search starts when the allocation
    only reads its first level off the start (nothing else would use the time), not when
    the allocation's levels could use it (two LPs asked for)."""
    import time

    from pipeline.planning import optimized
    from pipeline.planning.local_search import Score, SearchReport

    calls: list[dict] = []

    def fake_search(scorer, arcs, **kw):
        calls.append(kw)
        return arcs, SearchReport(start=kw["start"], best=kw["start"])

    monkeypatch.setattr(optimized, "local_search", fake_search)
    monkeypatch.setattr(optimized, "_thin_repair", lambda scorer, arcs, best, how, st: (arcs, best, how))
    st = optimized._State(t0=time.perf_counter(), budget=100.0)
    st.start_only = start_only
    best = Score(zeros=0, t=1.0, seconds=60.0)
    optimized._improve(None, np.zeros((1, 1), np.int64), "plan", best, st)  # type: ignore[arg-type]
    assert len(calls) == (1 if start_only else 0)


def test_a_warm_level_lp_that_fails_is_reported_by_its_status_not_as_a_time_limit(monkeypatch) -> None:
    """The warm levels stop at a level LP HiGHS does not solve, after one re-pin and one
    cold solve failed too (tests/test_leximin_repin.py: where they succeed); the status
    names what happened (San Francisco's flights: "Infeasible" after ~640 pinned pairs,
    reported as "time limit: levels left" before), and the levels so far are kept."""
    from pipeline.planning import leximin

    inst = small(0, radio=RADIOS["decay"])
    plan = stay_plan(inst)
    model = build_allocation_lp(inst, plan_capacity(inst, plan))
    orig = leximin._WarmModel.solve

    def solve(self, time_limit_s):
        r = orig(self, time_limit_s)
        if self.lps >= 2:  # every LP after the first "fails"
            r.status = "Infeasible"
        return r

    monkeypatch.setattr(leximin._WarmModel, "solve", solve)
    run = leximin_shares_warm(model)
    assert run.status.startswith("level LP: Infeasible")
    assert run.repins == 1 and run.lps == 5  # level 1; the failed LP, re-pinned, cold; the tie-break
    assert len(run.levels) == 1 and run.x is not None


def test_warm_levels_from_a_start_keep_the_start_lps_time_for_the_tie_break() -> None:
    """From a start the first LP is the crossover's (~0 s), so the tie-break's reserve is
    at least the start's own LP: a limit only 4 % above the start's seconds stops the
    levels after the first and the tie-break is solved (the default city's build on
    c618a61: the levels ran to the limit, "tie-break not solved", total throughput 704
    Mbit/s where the solved tie-break gave 1,068)."""
    import dataclasses

    inst = small(0, radio=RADIOS["decay"])
    plan = stay_plan(inst)
    model = build_allocation_lp(inst, plan_capacity(inst, plan))
    start = dataclasses.replace(_start(inst, plan, "ipm"), seconds=5.0)
    full = leximin_shares_warm(model, start=start)
    assert full.complete and len(full.levels) > 1  # with no limit: every level
    run = leximin_shares_warm(model, start=start, time_limit_s=5.2)
    assert run.status == "time limit: levels left", run.status  # no "tie-break not solved"
    assert len(run.levels) == 1 and not run.complete
    assert run.x is not None and np.isclose(run.levels[0]["value"], full.levels[0]["value"], rtol=1e-6)

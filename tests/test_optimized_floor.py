"""``optimized`` is never below ``stay`` (issue 19: on the default city at 60 s it returned
0.0183 against stay's 0.0303): at every time limit and objective, and when the final
allocation of its flights falls back (its first LP cut by the time limit), it returns
the stay plan with the floor's eq. (10) shares and says so."""

from __future__ import annotations

import numpy as np
import pytest
from instances import checker_problems, contract_violations, reference_objective, small

from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.exact import plan_exact
from pipeline.planning.network import build_network
from pipeline.planning.objectives import Objective
from pipeline.planning.optimized import plan_optimized
from pipeline.planning.start import start_sites
from pipeline.planning.stay import plan_stay, stay_plan
from pipeline.planning.stay_floor import floor_alpha_bound, floor_bound, stay_floor

#: 30 areas, 40 steps, 5 UAVs: before the floor, optimized scored 0.054 here at 0.5-5 s
#: (greedy first columns) against stay's 0.313
MID = dict(n_areas=30, n_zones=16, n_sites=3, steps=40, drones=5, battery_steps=8, window_steps=6)
#: the floor's LP and stay's allocation are different solves of one LP: equal to this
REL = 2e-5


def stay_value(inst, name: str) -> float:
    return reference_objective(inst, plan_stay(inst, objective=Objective(name)).allocation)


@pytest.fixture(scope="module")
def mid():
    """The instance and the stay flights' eq. (10) optimum (leximin's first level and the
    paper allocation's first stage are this one LP: ``allocate_spectrum`` with
    ``lexicographic=False`` solves it alone)."""
    inst = small(0, **MID)
    value = reference_objective(inst, allocate_spectrum(inst, stay_plan(inst), lexicographic=False).allocation)
    return inst, {"leximin": value, "paper": value}


@pytest.mark.parametrize("name", ["leximin", "paper"])
@pytest.mark.parametrize("limit_s", [0.5, 1.0, 2.0, pytest.param(5.0, marks=pytest.mark.slow)])
def test_never_below_stay_at_any_limit(mid, name, limit_s):
    inst, stay = mid
    res = plan_optimized(inst, objective=Objective(name), time_limit_s=limit_s)
    got = reference_objective(inst, res.allocation)
    assert got >= stay[name] * (1 - REL)
    assert got == pytest.approx(res.objective, rel=1e-6, abs=1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert checker_problems(inst, res.plan, res.allocation, "optimized") == []
    cands = next(h for h in res.report["history"] if h.get("stage") == "candidates")
    assert "stay plan" in cands  # the stay flights are always a candidate
    assert res.upper_bound >= res.objective and np.isfinite(res.upper_bound)
    assert res.gap == pytest.approx(1 - res.objective / res.upper_bound, abs=1e-9)


def _cut_short(monkeypatch) -> list[str]:
    """The allocation stage's LPs report the time limit: leximin's first level ends
    without a solution and the paper's eq. (10) LP raises, as when the limit cuts them
    (the floor's and the scorer's LPs are their own solves, not patched)."""
    from pipeline.errors import SolverError
    from pipeline.planning import objectives
    from pipeline.planning.leximin import LeximinRun

    calls: list[str] = []

    def leximin_cut(model, *, time_limit_s=None, **kw):
        calls.append("leximin")
        return LeximinRun(x=None, status="Time limit reached")

    def paper_cut(*args, **kw):
        calls.append("paper")
        raise SolverError("allocation LP: Time limit reached", field="allocation")

    monkeypatch.setattr(objectives, "leximin_shares_warm", leximin_cut)
    monkeypatch.setattr(objectives, "allocate_spectrum", paper_cut)
    return calls


@pytest.mark.parametrize("name", ["leximin", "paper"])
def test_a_fallen_back_final_allocation_returns_the_stay_plan(monkeypatch, name):
    """small(0)'s chosen flights (1.674 with their LP at 10 s, above stay's
    1.617) get the equal split when the final allocation's LPs hit the time limit; the
    stay plan with the floor's shares is returned instead, and the report says so."""
    from pipeline.planning import optimized

    inst = small(0)
    stay = stay_value(inst, name)
    calls = _cut_short(monkeypatch)
    # without the scorer's shares of the flights (next test): the floor's are the best left
    monkeypatch.setattr(optimized, "_keep_scored", lambda inst, scorer, arcs, alloc, how, objective: (alloc, how))
    res = plan_optimized(inst, objective=Objective(name), time_limit_s=10)
    assert calls
    assert res.report["integer_plan"].startswith("stay plan (the floor): the final allocation of ")
    assert "equal split" in res.report["integer_plan"]
    assert res.report["floor"]["returned"]
    assert reference_objective(inst, res.allocation) >= stay * (1 - REL)
    want = stay_plan(inst)
    assert np.array_equal(res.plan.action, want.action) and np.array_equal(res.plan.zone, want.zone)
    assert checker_problems(inst, res.plan, res.allocation, "optimized") == []
    assert res.allocation.info["objective"] == name  # run_strategy keeps these shares
    assert res.upper_bound >= res.objective
    assert res.gap == pytest.approx(1 - res.objective / res.upper_bound, abs=1e-9)


@pytest.mark.parametrize("name", ["leximin", "paper"])
def test_a_fallen_back_final_allocation_keeps_the_scorers_shares_of_the_flights(monkeypatch, name):
    """Same cut: the chosen flights' eq. (10) shares from the scorer (their LP solved during
    the search) replace the equal split, above the stay plan (late-decay:0 at 600 s: a
    rounding the scorer had at 0.1690 was returned as the stay plan's 0.0415)."""
    inst = small(0)
    stay = stay_value(inst, name)
    calls = _cut_short(monkeypatch)
    res = plan_optimized(inst, objective=Objective(name), time_limit_s=10)
    assert calls
    assert "the scorer's eq. (10) shares kept" in res.report["integer_plan"]
    assert not res.report["floor"]["returned"]
    assert res.objective > stay * (1 + 1e-3)
    assert reference_objective(inst, res.allocation) == pytest.approx(res.objective, rel=1e-9)
    assert contract_violations(inst, res.plan, res.allocation) == []
    assert checker_problems(inst, res.plan, res.allocation, "optimized") == []
    assert res.allocation.info["objective"] == name  # run_strategy keeps these shares
    assert res.upper_bound >= res.objective


def test_a_completed_final_allocation_is_kept():
    """Same instance with the allocation given its time: the rounding's 1.674 is returned,
    not the stay plan (the floor replaces only a worse result)."""
    inst = small(0)
    res = plan_optimized(inst, objective=Objective("leximin"), time_limit_s=10)
    assert not res.report["floor"]["returned"]
    assert res.objective > stay_value(inst, "leximin") * (1 + 1e-3)


@pytest.mark.parametrize("seed", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_the_best_alpha_at_the_stay_duals_certifies_a_stay_optimal_instance(seed):
    """On MID the stay plan is the optimum (seed 2: the exact MILP proves it in ~40 s;
    seed 1: the master's bound agrees): α = m(w) at the stay LP's duals leaves the bound
    60-80 % above it; the best α for the same w (one coverage LP, < 0.1 s) reaches it."""
    inst = small(seed, **MID)
    net = build_network(inst, start_zone=start_sites(inst))
    floor = stay_floor(inst, net, time_limit_s=10)
    crude = floor_bound(inst, net, floor.w)
    b_alpha, info = floor_alpha_bound(inst, net, floor.w, time_limit_s=30)
    assert info["converged"]
    assert crude > 1.5 * floor.objective
    assert b_alpha >= floor.objective * (1 - 1e-6)  # the stay plan is feasible: no valid bound is below it
    assert b_alpha == pytest.approx(floor.objective, rel=1e-5)
    if seed == 2:
        exact = plan_exact(inst, time_limit_s=120)
        assert exact.proven_optimal and b_alpha >= exact.objective * (1 - 1e-6)


@pytest.mark.parametrize("seed", [1, pytest.param(0, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
def test_floor_bound_is_never_below_the_exact_optimum(seed):
    inst = small(seed)
    net = build_network(inst, start_zone=start_sites(inst))
    floor = stay_floor(inst, net, time_limit_s=10)
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    assert floor_bound(inst, net, floor.w) >= exact.objective - 1e-6 * max(1.0, exact.objective)
    # the best α for the same w: between the optimum and floor_bound's α = m(w)
    b_alpha, info = floor_alpha_bound(inst, net, floor.w, time_limit_s=30)
    assert info["converged"]
    assert exact.objective - 1e-6 * max(1.0, exact.objective) <= b_alpha <= floor_bound(inst, net, floor.w) + 1e-12
    assert floor.objective == pytest.approx(reference_objective(inst, floor.result.allocation), rel=1e-9)
    assert floor.objective <= exact.objective * (1 + 1e-6) + 1e-9


@pytest.mark.parametrize("seed", [0, 3])
def test_the_masters_first_lp_is_never_below_the_stay_floor(seed):
    """The stay flights are path columns of the master (``optimized._add_stay_columns``):
    its first LP is at least the floor's eq. (10) LP.  Over the greedy and phase-1 columns
    alone it was 0.211 (seed 0) and 0.138 (seed 3) against the floor's 0.313 and 0.336."""
    from pipeline.planning.optimized import _add_stay_columns
    from pipeline.planning.relaxation import build_master, cut_horizon
    from pipeline.planning.stay_floor import stay_arcs

    inst = small(seed, **MID)
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    floor = stay_floor(inst, time_limit_s=30)
    assert floor.optimal
    plain, _ = build_master(cut, net, "path")
    before = plain.solve(60).objective
    assert before < floor.objective * (1 - 0.1)  # the instance shows what the columns change
    master, _ = build_master(cut, net, "path")
    assert _add_stay_columns(master, net, stay_arcs(floor.plan, net)) >= 1
    r = master.solve(60)
    assert r.optimal and r.objective >= floor.objective * (1 - REL)


@pytest.mark.slow
def test_stay_optimal_instance_is_certified_in_one_round():
    """MID seed 0: the stay plan is the LP optimum (0.3133); with the stay columns stage 1
    converges on its first master and the gap is closed at 20 s (without them: bound
    0.5468, gap 43 %)."""
    inst = small(0, **MID)
    res = plan_optimized(inst, time_limit_s=20)
    assert res.objective >= stay_value(inst, "leximin") * (1 - REL)
    assert res.gap <= 1e-6

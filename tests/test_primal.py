"""Integer plans from the path master's LP (:mod:`pipeline.planning.primal`): the
largest-remainder rounding by hand; the LP dive's plans are feasible, never above the
exact optimum, never below the paper's rounding of the same LP on these instances, and
strictly above it where the paper's rule loses value (values measured, then checked
against plan_exact)."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
from instances import contract_violations, small, solved_path_master

from pipeline.planning import primal
from pipeline.planning.exact import final_allocation, plan_exact
from pipeline.planning.local_search import PlanScorer
from pipeline.planning.optimized import _fallback_plan
from pipeline.planning.rounding import plan_from_arcs, tail_plan

MID = dict(n_areas=10, n_zones=8, n_sites=2, steps=12, drones=4, battery_steps=5)


def test_largest_remainder_places_floors_then_the_largest_remainders_per_site():
    # site 0 has 2 UAVs on paths 0-2, site 1 has 1 UAV on paths 3-4
    m = SimpleNamespace(path_site=[0, 0, 0, 1, 1], site_uavs=np.array([2, 1]))
    # site 0: ⌊1.4⌋ = 1 on path 0, then the largest remainder (0.4 > 0.35 > 0.25) is path 0 again
    assert primal.largest_remainder(m, np.array([1.4, 0.35, 0.25, 0.6, 0.4])).tolist() == [2, 0, 0, 1, 0]
    # every λ < 1: the n_r paths of largest λ (site 0: 0.9 and 0.6; site 1: 0.55)
    assert primal.largest_remainder(m, np.array([0.9, 0.6, 0.5, 0.45, 0.55])).tolist() == [1, 1, 0, 0, 1]
    # a base (the dive's bounds) is kept: path 2 fixed, one UAV left for site 0
    assert primal.largest_remainder(m, np.array([0.9, 0.1, 1.0, 1.0, 0.0]),
                                    base=np.array([0, 0, 1, 0, 0])).tolist() == [1, 0, 1, 1, 0]


# (instance, the paper rounding's eq. (10) below the dive's: measured)
CASES = {
    "small1": (lambda: small(1), False),
    "small7": (lambda: small(7), True),
    "mid1": (lambda: small(1, **MID), True),
    "mid3": (lambda: small(3, **MID), True),
    "mid4": (lambda: small(4, **MID), False),
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_dive_gives_a_feasible_plan_between_the_paper_rounding_and_the_optimum(case):
    make, strictly = CASES[case]
    inst = make()
    cut, net, master, r, first = solved_path_master(inst)
    lam = master.path_flows(r.x)
    scorer = PlanScorer(cut, net, secondary="none")
    paper, _ = _fallback_plan(master, r, first)
    res = primal.dive(master, lam, probe=3, price_rounds=2, time_limit_s=30)
    assert res.arcs is not None and res.complete
    assert np.bincount(primal.site_of_paths(master), weights=res.counts).tolist() == master.site_uavs.tolist()
    value = scorer.score(res.arcs).t
    assert res.lp_value == pytest.approx(value, rel=1e-6, abs=1e-9)  # the last LP is over the fixed flights
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    tol = 1e-6 * max(1.0, exact.objective)
    assert value <= exact.objective + tol
    paper_t = scorer.score(paper).t
    assert value >= paper_t - tol
    assert (value > paper_t + tol) == strictly
    plan = tail_plan(inst, plan_from_arcs(net, res.arcs))
    alloc = final_allocation(inst, plan, None, time_limit_s=30)
    assert contract_violations(inst, plan, alloc.allocation) == []
    assert alloc.objective == pytest.approx(value, rel=1e-6, abs=1e-9)


def test_the_dive_restores_the_master():
    inst = small(3, **MID)
    _, _, master, r, _ = solved_path_master(inst)
    lp = master.h.getLp()
    lo, cost = np.asarray(lp.col_lower_).copy(), np.asarray(lp.col_cost_).copy()
    primal.dive(master, master.path_flows(r.x), probe=3, time_limit_s=30)
    lp = master.h.getLp()
    n = len(lo)
    assert np.array_equal(np.asarray(lp.col_lower_)[:n], lo) and np.array_equal(np.asarray(lp.col_cost_)[:n], cost)
    assert master.solve().objective == pytest.approx(r.objective, rel=1e-9)


@pytest.mark.parametrize("case", ["small7", "mid1", "mid3"])
def test_a_dive_of_one_lp_ends_by_the_largest_remainder_of_that_lp(case):
    # max_lps=1 (optimized's cap when few master LPs fit): one LP (⌊λ⌋ and one path per
    # site fixed), then the largest remainder of its λ above those bounds; a feasible plan
    # with every site's UAVs, never above the exact optimum, here never below the paper
    # rounding of the same LP
    make, _ = CASES[case]
    inst = make()
    cut, net, master, r, first = solved_path_master(inst)
    scorer = PlanScorer(cut, net, secondary="none")
    res = primal.dive(master, master.path_flows(r.x), per_site=True, max_lps=1, time_limit_s=30)
    assert res.info["dives"] == 1 and res.arcs is not None
    assert np.bincount(primal.site_of_paths(master), weights=res.counts).tolist() == master.site_uavs.tolist()
    value = scorer.score(res.arcs).t
    exact = plan_exact(inst, time_limit_s=60)
    tol = 1e-6 * max(1.0, exact.objective)
    assert value <= exact.objective + tol
    assert value >= scorer.score(_fallback_plan(master, r, first)[0]).t - tol
    plan = tail_plan(inst, plan_from_arcs(net, res.arcs))
    alloc = final_allocation(inst, plan, None, time_limit_s=30)
    assert contract_violations(inst, plan, alloc.allocation) == []
    assert alloc.objective == pytest.approx(value, rel=1e-6, abs=1e-9)


def test_a_per_site_batch_fixes_that_many_uavs_of_each_site_per_lp():
    # site 0 has 3 UAVs (paths 0-2), site 1 has 1 (paths 3-4); nothing fixed yet
    m = SimpleNamespace(path_site=[0, 0, 0, 1, 1], site_uavs=np.array([3, 1]))
    lam = np.array([1.6, 0.9, 0.5, 0.3, 0.7])
    # ⌊λ⌋: path 0 once; batch 2: site 0 gets path 1 (0.9) then path 0 again (0.6 > 0.5),
    # site 1 (room 1) only its largest, path 4
    (opt,) = primal._next_fixes(m, lam, np.zeros(5, dtype=np.int64), True, batch=2)
    assert opt.tolist() == [2, 1, 0, 0, 1]
    (one,) = primal._next_fixes(m, lam, np.zeros(5, dtype=np.int64), True)
    assert one.tolist() == [1, 1, 0, 0, 1]


def test_optimized_caps_the_large_dive_at_the_master_lps_that_fit():
    from pipeline.planning.master_lp import MASTER_IPM_MIN_SHARES
    from pipeline.planning.optimized import DIVE_LP_MARGIN, _dive_lps, _lp_dive, _State

    st = _State(t0=time.perf_counter(), budget=600.0)
    st.history = [{"stage": 1, "master_seconds": 50.0}, {"stage": 1, "master_seconds": 100.0}, {"stage": "alpha"}]
    # stage 1's last master LP took 100 s: a dive LP is taken as DIVE_LP_MARGIN x that
    assert _dive_lps(st, 300.0) == int(300.0 // (DIVE_LP_MARGIN * 100.0)) == 2
    assert _dive_lps(_State(t0=0.0, budget=1.0), 5.0) == 1  # no stage-1 LP measured: one
    # not one fits (the 600 s waves run: 145 s of dive cut in its first ~70 s LP): no dive
    big = SimpleNamespace(model=SimpleNamespace(s_a=np.zeros(MASTER_IPM_MIN_SHARES + 1)))
    assert _lp_dive(big, st, np.zeros(3), 120.0) is None  # type: ignore[arg-type]
    assert st.history[-1]["skipped"] == "no master LP fits"


def test_optimized_skips_the_integer_phase_only_on_a_large_master_whose_roundings_leave_pairs_unserved():
    from pipeline.planning.local_search import Score
    from pipeline.planning.master_lp import MASTER_IPM_MIN_SHARES
    from pipeline.planning.optimized import _sparse_cover

    big = SimpleNamespace(model=SimpleNamespace(s_a=np.zeros(MASTER_IPM_MIN_SHARES + 1)))
    small_master = SimpleNamespace(model=SimpleNamespace(s_a=np.zeros(MASTER_IPM_MIN_SHARES)))
    unserved, served = {1: Score(zeros=130, t=0.0)}, {1: Score(zeros=0, t=0.25)}
    assert _sparse_cover(big, unserved)  # type: ignore[arg-type]
    assert not _sparse_cover(big, served)  # type: ignore[arg-type]
    assert not _sparse_cover(small_master, unserved)  # type: ignore[arg-type]
    assert not _sparse_cover(big, {})  # type: ignore[arg-type]
    # the largest remainder of the same λ serves every pair: the dive (which ends by it) runs
    assert not _sparse_cover(big, unserved, 0)  # type: ignore[arg-type]
    assert _sparse_cover(big, unserved, 3)  # type: ignore[arg-type]
    assert _sparse_cover(big, unserved, None)  # type: ignore[arg-type]


def test_the_largest_remainders_unserved_pairs_are_counted_without_an_lp():
    from pipeline.planning.optimized import _remainder_zeros, _State

    inst = small(3, **MID)
    cut, net, master, r, _ = solved_path_master(inst)
    scorer = PlanScorer(cut, net, secondary="none")
    st = _State(t0=time.perf_counter(), budget=60.0)
    zeros = _remainder_zeros(master, scorer, r, st)
    arcs = primal.arcs_from_counts(master, primal.largest_remainder(master, master.path_flows(r.x)))
    assert zeros == scorer.zeros(arcs) and st.history[-1] == {"stage": "largest-remainder", "zeros": zeros}
    assert scorer.evaluations == 0  # array products, no allocation LP
    # one of its paths flown by every UAV covers a subset of its cells: no fewer pairs unserved
    assert scorer.zeros(np.repeat(arcs[:1], len(arcs), axis=0)) >= zeros
    assert _remainder_zeros(master, scorer, None, st) is None


def test_a_capped_per_site_fix_raises_the_largest_fractions_first():
    # one UAV at each of 4 sites (two paths each): one path per site would fix the whole
    # fleet before the LP; a cap of 2 raises the two largest fractions (0.8 at site 2,
    # 0.7 at site 0), leaves sites 1 and 3 free; a cap ≥ the sites changes nothing
    m = SimpleNamespace(path_site=[0, 0, 1, 1, 2, 2, 3, 3], site_uavs=np.array([1, 1, 1, 1]))
    lam = np.array([0.7, 0.3, 0.4, 0.6, 0.8, 0.2, 0.5, 0.5])
    zero = np.zeros(8, dtype=np.int64)
    (capped,) = primal._next_fixes(m, lam, zero, True, cap=2)
    assert capped.tolist() == [1, 0, 0, 0, 1, 0, 0, 0]
    (free,) = primal._next_fixes(m, lam, zero, True)
    assert free.tolist() == [1, 0, 0, 1, 1, 0, 1, 0]
    (same,) = primal._next_fixes(m, lam, zero, True, cap=4)
    assert same.tolist() == free.tolist()
    (one,) = primal._next_fixes(m, lam, zero, True, cap=0)  # at least one raise: the dive moves
    assert one.sum() == 1 and one[4] == 1


def test_a_dive_of_two_lps_leaves_free_uavs_for_its_first_lp():
    # one UAV per site: the first LP of a 2-LP dive fixes ⌈D / 3⌉ UAVs, not all D, so the
    # LP still places the others; the plan is feasible and never above the exact optimum
    inst = small(3, n_areas=10, n_zones=8, n_sites=3, steps=12, drones=3, battery_steps=5)
    cut, net, master, r, first = solved_path_master(inst)
    assert master.site_uavs.tolist() == [1, 1, 1]
    res = primal.dive(master, master.path_flows(r.x), per_site=True, max_lps=2, time_limit_s=30)
    fixed = [row["fixed"] for row in res.info["dive_log"]]
    assert fixed[0] <= 1 + int(np.floor(master.path_flows(r.x) + primal.INT_TOL).sum())
    assert np.bincount(primal.site_of_paths(master), weights=res.counts).tolist() == [1, 1, 1]
    value = PlanScorer(cut, net, secondary="none").score(res.arcs).t
    assert value <= plan_exact(inst, time_limit_s=60).objective + 1e-6

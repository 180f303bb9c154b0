"""The support swaps (:mod:`pipeline.planning.support_swaps`): the swaps' weights and order
by hand; on solved masters, from the worst rounding of the LP (every UAV of a site on its
path of smallest positive λ) the swaps climb to the exact optimum where the columns hold
it, never above it, every plan feasible; from the largest remainder never lower."""

from __future__ import annotations

import time

import numpy as np
import pytest
from instances import contract_violations, small, solved_path_master, worst_rounding

from pipeline.planning import primal
from pipeline.planning.exact import final_allocation, plan_exact
from pipeline.planning.local_search import PlanScorer, Score, try_move
from pipeline.planning.rounding import plan_from_arcs, tail_plan
from pipeline.planning.support_swaps import column_of_uavs, ranked_swaps, support_swap_search

MID = dict(n_areas=10, n_zones=8, n_sites=2, steps=12, drones=4, battery_steps=5)  # as tests/test_primal.py


def test_the_swaps_move_a_uav_from_a_path_the_lp_wants_less_of_to_one_it_wants_more_of():
    # site 0: paths 0-2, site 1: paths 3-4; UAVs fly paths 1, 2 (site 0) and 4 (site 1)
    path_site = np.array([0, 0, 0, 1, 1])
    lam = np.array([1.4, 0.35, 0.25, 0.6, 0.4])
    column = np.array([1, 2, 4])
    # counts 0,1,1,0,1; λ − count = 1.4, −0.65, −0.75, 0.6, −0.6; weight min(deficit, excess)
    assert ranked_swaps(lam, path_site, column) == [(pytest.approx(0.75), 2, 0), (pytest.approx(0.65), 1, 0),
                                                    (pytest.approx(0.6), 4, 3)]
    # a UAV on no column is never moved (path 1 is then flown by none: excess 0.35)
    assert ranked_swaps(lam, path_site, np.array([-1, 2, 4])) == [(pytest.approx(0.75), 2, 0),
                                                                  (pytest.approx(0.6), 4, 3),
                                                                  (pytest.approx(0.35), 2, 1)]
    # a deficit within the LP's tolerance is no swap
    assert ranked_swaps(np.array([1.4, 0.9999, 0.25, 1.0, 0.0]), path_site, np.array([1, 0, 3])) == []


def test_each_uav_is_mapped_to_the_column_it_flies():
    cols = [np.array([1, 2, 3]), np.array([4, 5, 6])]
    arcs = np.array([[4, 5, 6], [1, 2, 3], [1, 2, 4]])
    assert column_of_uavs(cols, arcs).tolist() == [1, 0, -1]


_worst_rounding = worst_rounding


# (instance, the swaps from the worst rounding reach the exact optimum: measured)
CASES = {
    "small1": (lambda: small(1), True),
    "small7": (lambda: small(7), True),
    "mid1": (lambda: small(1, **MID), False),  # 0.4227 of 0.4936
    "mid3": (lambda: small(3, **MID), True),
    "mid4": (lambda: small(4, **MID), True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_swaps_climb_from_the_worst_rounding_never_above_the_optimum(case):
    make, reaches = CASES[case]
    inst = make()
    cut, net, master, r, _ = solved_path_master(inst)
    lam = master.path_flows(r.x)
    scorer = PlanScorer(cut, net, secondary="none")
    arcs = primal.arcs_from_counts(master, _worst_rounding(master, lam))
    start = scorer.score(arcs)
    kw = dict(lam=lam, path_arcs=master.path_arcs, path_site=np.asarray(master.path_site))
    out, best, rep = support_swap_search(scorer, arcs, deadline=time.perf_counter() + 60, start=start, **kw)
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    tol = 1e-6 * max(1.0, exact.objective)
    assert best.t > start.t + tol and rep.accepted >= 1 and rep.tried >= rep.accepted
    assert best.t <= exact.objective + tol
    assert (best.t >= exact.objective - tol) == reaches
    assert scorer.score(out).t == pytest.approx(best.t, rel=1e-9)
    plan = tail_plan(inst, plan_from_arcs(net, out))
    alloc = final_allocation(inst, plan, None, time_limit_s=30)
    assert contract_violations(inst, plan, alloc.allocation) == []
    assert alloc.objective == pytest.approx(best.t, rel=1e-6, abs=1e-9)
    # from the largest remainder of the same LP: never lower, never above the optimum
    lr = primal.arcs_from_counts(master, primal.largest_remainder(master, lam))
    s_lr = scorer.score(lr)
    _, b_lr, _ = support_swap_search(scorer, lr, deadline=time.perf_counter() + 60, start=s_lr, **kw)
    assert s_lr.t - tol <= b_lr.t <= exact.objective + tol


def _worst_start(inst):
    """(master, its LP's λ, a scorer, the worst rounding's arcs, their score)."""
    cut, net, master, r, _ = solved_path_master(inst)
    lam = master.path_flows(r.x)
    scorer = PlanScorer(cut, net, secondary="none")
    arcs = primal.arcs_from_counts(master, _worst_rounding(master, lam))
    return master, lam, scorer, arcs, scorer.score(arcs)


def test_no_swap_is_tried_past_the_deadline():
    master, lam, scorer, arcs, start = _worst_start(small(3, **MID))
    out, best, rep = support_swap_search(scorer, arcs, lam=lam, path_arcs=master.path_arcs,
                                         path_site=np.asarray(master.path_site), deadline=time.perf_counter(),
                                         start=start)
    assert rep.tried == 0 and best is start and np.array_equal(out, arcs)


def test_optimized_swaps_only_the_dives_plan():
    # the swaps follow the LP the plan was rounded from: the LP dive's plan (its last λ in
    # _State.support); the MILP's plan or a repaired rounding is left to the local search
    from pipeline.planning import optimized

    master, lam, scorer, arcs, start = _worst_start(small(3, **MID))
    st = optimized._State(t0=time.perf_counter(), budget=60.0, support=lam)
    info: dict = {}
    out, best, how = optimized._support_swaps(scorer, arcs, start, "restricted MILP (Optimal)", st, master, info)
    assert out is arcs and best is start and how == "restricted MILP (Optimal)" and "support_swaps" not in info
    out, best, how = optimized._support_swaps(scorer, arcs, start, "LP dive (1 LPs)", st, master, info)
    assert best.t > start.t and how.startswith("LP dive (1 LPs) + support swaps (")
    assert info["support_swaps"]["accepted"] >= 1


def test_a_tie_in_eq10_keeps_no_swap_and_computes_no_secondary_criterion():
    # the same flights with two UAVs' rows exchanged: the same LP, the same eq. (10): a tie
    master, lam, _, arcs, _ = _worst_start(small(3, **MID))
    scorer = PlanScorer(master.instance, master.net, secondary="worst-share")
    best = scorer.score(arcs)
    trial = arcs[[1, 0, *range(2, len(arcs))]]
    assert not np.array_equal(trial, arcs)
    sc, ok = try_move(scorer, best, trial, time.perf_counter() + 60, secondary=False)
    assert sc.ties(best) and not ok and np.isnan(sc.second) and np.isnan(best.second)
    # the local search's rule: the tie goes to the secondary LP of both (equal here: kept out)
    sc, ok = try_move(scorer, best, trial, time.perf_counter() + 60)
    assert not ok and np.isfinite(sc.second) and np.isfinite(best.second)
    assert sc.second == pytest.approx(best.second, rel=1e-6)
    # the swaps never ask for it: every swap of this scorer ties (its eq. (10) is constant)
    class Flat(PlanScorer):
        asked = 0

        def _score(self, arcs, *, time_limit_s):
            return Score(zeros=0, t=0.5, seconds=0.01)

        def second(self, sc, *, time_limit_s=None):
            Flat.asked += 1
            sc.second = float(self.evaluations)

    flat = Flat(master.instance, master.net, secondary="worst-share")
    start = flat.score(arcs)
    n_swaps = len(ranked_swaps(lam, np.asarray(master.path_site), column_of_uavs(master.path_arcs, arcs)))
    out, best, rep = support_swap_search(flat, arcs, lam=lam, path_arcs=master.path_arcs,
                                         path_site=np.asarray(master.path_site), deadline=time.perf_counter() + 60,
                                         start=start)
    assert n_swaps >= 1 and rep.tried == n_swaps and rep.accepted == 0 and Flat.asked == 0
    assert best is start and np.array_equal(out, arcs)


def test_the_swaps_leave_the_local_search_time_for_two_moves():
    from pipeline.planning.optimized import LS_KEEP_MOVES, SWAP_SHARE, swap_deadline

    assert LS_KEEP_MOVES >= 2.0  # _improve runs the local search when two of its moves fit
    # cheap LPs: the swaps' share of the time decides (5 s LPs, 180 s left)
    assert swap_deadline(100.0, 280.0, 5.0) == pytest.approx(100.0 + SWAP_SHARE * 180.0)
    # dear LPs (20 s, 88 s left): the local search keeps LS_KEEP_MOVES of them
    d = swap_deadline(100.0, 188.0, 20.0)
    assert d == pytest.approx(188.0 - LS_KEEP_MOVES * 20.0) and 188.0 - d >= 2.0 * 20.0
    # never past the end, even when no move fits
    assert swap_deadline(100.0, 110.0, 20.0) < 110.0

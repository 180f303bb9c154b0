"""Flights scored side by side (:meth:`PlanScorer.score_batch`, ``workers``): the same
scores as one by one, the batch's best improving move kept, and the local search and the
support swaps with two workers never below their start, every kept plan feasible."""

from __future__ import annotations

import time

import numpy as np
import pytest
from instances import checker_problems, eq10, grounded, small, solved_path_master, worst_rounding
from instances import scorer_setup as setup

from pipeline.planning import primal
from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.exact import plan_exact
from pipeline.planning.local_search import PlanScorer, _ranked_moves, _weights, better, local_search, try_moves
from pipeline.planning.rounding import plan_from_arcs, tail_plan
from pipeline.planning.support_swaps import support_swap_search


def _moves(scorer: PlanScorer, arcs: np.ndarray) -> list[np.ndarray]:
    """The ranked re-routes of every UAV from ``arcs`` for the score's pair duals."""
    best = scorer.score(arcs)
    out = []
    for _, d, path in _ranked_moves(scorer.net, arcs, _weights(scorer, best, "duals")):
        trial = arcs.copy()
        trial[d] = path
        out.append(trial)
    return out


@pytest.mark.parametrize("seed", [0, 2])
def test_a_batch_scores_what_one_by_one_scores_and_caches_it(seed):
    cut, net, _ = setup(small(seed, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5))
    start = grounded(net, cut)
    par = PlanScorer(cut, net, secondary="none", workers=2)
    trials = _moves(par, start)
    assert len(trials) >= 2
    got = par.score_batch(trials)
    assert par.batches == 1 and par.evaluations == 1 + len(trials)  # the start, then each trial once
    one = PlanScorer(cut, net, secondary="none", workers=1)
    for trial, sc in zip(trials, got, strict=True):
        ref = one.score(trial)
        assert (sc.zeros, sc.t) == (ref.zeros, pytest.approx(ref.t, rel=1e-9, abs=1e-12))
        assert par.known(trial) is sc  # cached: a later score() is no LP
    par.score_batch(trials)
    assert par.evaluations == 1 + len(trials) and par.batches == 1


def test_try_moves_keeps_the_best_improving_move_of_the_batch_not_the_first():
    cut, net, _ = setup(small(0, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5))
    start = grounded(net, cut)
    scorer = PlanScorer(cut, net, secondary="none", workers=2)
    best = scorer.score(start)
    trials = _moves(scorer, start)
    scores = [scorer.score(a) for a in trials]
    up = [i for i, sc in enumerate(scores) if better(sc, best)]
    # two improving moves of different value, the smaller first
    pairs = [(i, j) for i in up for j in up if better(scores[j], scores[i])]
    assert pairs, "the grounded fleet should have two improving re-routes of different value"
    i, j = pairs[0]
    out, pick = try_moves(PlanScorer(cut, net, secondary="none", workers=2), best, [trials[i], trials[j]],
                          time.perf_counter() + 30)
    assert [ok for _, ok in out] == [True, True] and pick == 1
    out, pick = try_moves(scorer, best, [trials[j], trials[i]], time.perf_counter() + 30)
    assert pick == 0
    out, pick = try_moves(scorer, scores[j], [trials[i]], time.perf_counter() + 30)
    assert pick is None and out[0][1] is False


@pytest.mark.parametrize(("seed", "ranked"), [(0, False), (2, True), (4, True)])
def test_the_local_search_with_two_workers_never_lowers_eq10_and_keeps_feasible_plans(seed, ranked):
    inst = small(seed, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5)
    cut, net, _ = setup(inst)
    start = grounded(net, cut)
    scorer = PlanScorer(cut, net, secondary="worst-share", workers=2)
    arcs, rep = local_search(scorer, start, deadline=time.perf_counter() + 20, ranked=ranked)
    assert rep.accepted > 0 and scorer.batches > 0
    assert not better(rep.start, rep.best)
    assert eq10(inst, net, arcs) == pytest.approx(rep.best.t, rel=1e-6, abs=1e-9)  # the plan is the one scored
    assert eq10(inst, net, arcs) >= eq10(inst, net, start) - 1e-9
    plan = tail_plan(inst, plan_from_arcs(net, arcs))
    assert checker_problems(inst, plan, allocate_spectrum(inst, plan).allocation, "optimized") == []


@pytest.mark.parametrize("seed", [1, 7])
def test_the_support_swaps_with_two_workers_climb_from_the_worst_rounding_never_above_the_optimum(seed):
    inst = small(seed)
    cut, net, master, r, _ = solved_path_master(inst)
    lam = master.path_flows(r.x)
    scorer = PlanScorer(cut, net, secondary="none", workers=2)
    arcs = primal.arcs_from_counts(master, worst_rounding(master, lam))
    start = scorer.score(arcs)
    out, best, rep = support_swap_search(scorer, arcs, lam=lam, path_arcs=master.path_arcs,
                                         path_site=np.asarray(master.path_site), deadline=time.perf_counter() + 60,
                                         start=start)
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    tol = 1e-6 * max(1.0, exact.objective)
    assert best.t > start.t + tol and rep.accepted >= 1
    assert best.t <= exact.objective + tol
    assert PlanScorer(cut, net, secondary="none").score(out).t == pytest.approx(best.t, rel=1e-9)
    plan = tail_plan(inst, plan_from_arcs(net, out))
    assert checker_problems(inst, plan, allocate_spectrum(inst, plan).allocation, "optimized") == []

"""The scorer's dual ceiling (:meth:`PlanScorer.ceiling`): Σ over the covered (k,z) of
m_w(k,z) at another score's pair duals is an upper bound on eq. (10) of any flights, equal
to the score's own value at its flights; a move whose ceiling is below the score to beat
is not solved, and no move that the LP would have kept is lost."""

from __future__ import annotations

import time

import numpy as np
import pytest
from instances import WAVES_SMALL, small
from instances import scorer_setup as setup

from pipeline.planning.local_search import (
    SCHEDULE,
    PlanScorer,
    Score,
    _ranked_moves,
    _weights,
    local_search,
    repair_cover,
    reroute,
    try_move,
)
from pipeline.planning.random_instance import evacuation_waves

CASES = {
    "random-0": lambda: small(0, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5),
    "random-2": lambda: small(2, n_areas=10, n_zones=8, steps=12, drones=3, battery_steps=5),
    "random-5": lambda: small(5, n_areas=12, n_zones=8, steps=14, drones=3, battery_steps=5),
    "waves": lambda: evacuation_waves(**WAVES_SMALL),
}


def _served_start(name: str):
    """(cut, net, flights with no unserved servable pair: the greedy flights repaired)."""
    cut, net, first = setup(CASES[name]())
    arcs, _ = repair_cover(cut, net, first, deadline=time.perf_counter() + 30)
    return cut, net, arcs


def _moves(scorer: PlanScorer, arcs: np.ndarray, *, random: int = 0) -> list[np.ndarray]:
    """Every UAV's ranked re-route for each weight kind of the local search, from ``arcs``,
    then ``random`` re-routes of a random UAV for random weights (moves the duals did not
    choose, as the support swaps' are)."""
    best = scorer.score(arcs)
    out, seen = [], set()
    ranked = [(d, path) for kind in SCHEDULE
              for _, d, path in _ranked_moves(scorer.net, arcs, _weights(scorer, best, kind))]
    rng = np.random.default_rng(0)
    for _ in range(random):
        d = int(rng.integers(arcs.shape[0]))
        ranked.append((d, reroute(scorer.net, arcs, d, rng.random((scorer.net.steps, scorer.net.n_zones)))))
    for d, path in ranked:
        trial = arcs.copy()
        trial[d] = path
        key = trial.tobytes()
        if key not in seen and not np.array_equal(trial, arcs):
            seen.add(key)
            out.append(trial)
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_the_ceiling_bounds_every_flights_eq10_and_is_tight_at_its_own(name):
    cut, net, arcs = _served_start(name)
    scorer = PlanScorer(cut, net, secondary="none")
    base = scorer.score(arcs)
    if base.zeros:
        pytest.skip("the repair left an unserved pair: no eq. (10) to bound")
    # the duals are optimal (a small LP, simplex): strong duality at the score's own flights
    assert scorer.ceiling(arcs, base) == pytest.approx(base.t, rel=1e-6, abs=1e-9)
    plans = [arcs, *_moves(scorer, arcs, random=10)]
    refs = [scorer.score(p) for p in plans]
    assert len(plans) >= 3
    for ref in refs:  # any score's duals bound every plan (weak duality)
        for p, sc in zip(plans, refs, strict=True):
            assert scorer.ceiling(p, ref) >= sc.t * (1 - 1e-7) - 1e-9, (name, sc.t)
    assert scorer.ceiling(arcs, Score(zeros=0, t=1.0)) == float("inf")  # no duals: no ceiling


def test_a_move_below_the_ceiling_is_not_solved_and_no_kept_move_is_lost(monkeypatch):
    pruned_total = 0
    for name in CASES:
        cut, net, arcs = _served_start(name)
        ref = PlanScorer(cut, net, secondary="none")
        best = ref.score(arcs)
        if best.zeros:
            continue
        trials = _moves(ref, arcs, random=20)
        truth = [ref.score(t) for t in trials]  # every move's LP (cached in ref, not in screened)
        screened = PlanScorer(cut, net, secondary="none")
        screened.adopt(arcs, best)
        deadline = time.perf_counter() + 60
        for trial, sc in zip(trials, truth, strict=True):
            got, ok = try_move(screened, best, trial, deadline)
            _, ok_ref = try_move(ref, best, trial, deadline)
            assert ok == ok_ref, name  # the screen never changes the verdict
            if got.ceiling:
                pruned_total += 1
                assert sc.t < best.t and got.t >= sc.t * (1 - 1e-7) - 1e-9  # an upper bound of a worse move
        assert screened.evaluations == len(trials) - screened.bounded - screened.skipped
    assert pruned_total > 0, "no move fell below its ceiling: the screen is not exercised"


def _searches(scorer: PlanScorer, seed: int):
    """The support swaps from the worst rounding of small(seed)'s LP, then the local
    search from their plan (secondary none: deterministic given the LPs)."""
    from instances import solved_path_master, worst_rounding

    from pipeline.planning import primal
    from pipeline.planning.support_swaps import support_swap_search

    cut, net, master, r, _ = solved_path_master(small(seed))
    scorer.__init__(cut, net, secondary="none")
    lam = master.path_flows(r.x)
    arcs = primal.arcs_from_counts(master, worst_rounding(master, lam))
    arcs, _ = repair_cover(cut, net, arcs, deadline=time.perf_counter() + 30)
    swapped, best, srep = support_swap_search(scorer, arcs, lam=lam, path_arcs=master.path_arcs,
                                              path_site=np.asarray(master.path_site),
                                              deadline=time.perf_counter() + 60, start=scorer.score(arcs))
    out, lrep = local_search(scorer, swapped, deadline=time.perf_counter() + 60, start=best)
    return out, srep, lrep


def test_the_swaps_and_the_local_search_take_the_same_moves_with_fewer_lps(monkeypatch):
    bounded = 0
    for seed in (1, 3, 7):
        fast = PlanScorer.__new__(PlanScorer)
        got, srep, lrep = _searches(fast, seed)
        with monkeypatch.context() as m:
            m.setattr(PlanScorer, "ceiling", lambda self, a, sc: float("inf"))
            slow = PlanScorer.__new__(PlanScorer)
            ref, srep_ref, lrep_ref = _searches(slow, seed)
        np.testing.assert_array_equal(got, ref)
        assert (srep.accepted, lrep.accepted) == (srep_ref.accepted, lrep_ref.accepted)
        assert (srep.tried, lrep.tried) == (srep_ref.tried, lrep_ref.tried)  # the pruned moves count as tried
        # fewer LPs: one per pruned flights (a flights pruned twice is one LP of the unscreened run's cache)
        assert slow.bounded == 0 and slow.evaluations - fast.bounded <= fast.evaluations <= slow.evaluations
        assert (fast.evaluations < slow.evaluations) == (fast.bounded > 0)
        rows = [h for h in srep.history + lrep.history if h["ceiling"]]
        assert len(rows) == fast.bounded and not any(h["accepted"] for h in rows)
        bounded += fast.bounded
    assert bounded > 0, "no swap or move fell below its ceiling: the screen is not exercised"

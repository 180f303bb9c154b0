"""Restarts of the local search from kicked plans (issue 19): an iterated local search
past a local optimum of one-UAV moves; never below its start, within the exact optimum,
deterministic for a seed, and run by ``optimized`` only at a local optimum that is far
from the bound."""

from __future__ import annotations

import time

import numpy as np
import pytest
from instances import WAVES_SMALL, eq10, grounded, scorer_setup, small

from pipeline.planning import optimized
from pipeline.planning.exact import plan_exact
from pipeline.planning.local_search import RESTARTS_FRUITLESS, PlanScorer, better, local_search, restart_search
from pipeline.planning.random_instance import evacuation_waves


def _local_optimum(seed: int):
    inst = small(seed)
    cut, net, _ = scorer_setup(inst)
    scorer = PlanScorer(cut, net)
    arcs, rep = local_search(scorer, grounded(net, cut), deadline=time.perf_counter() + 30)
    assert rep.stale  # the search stopped at a local optimum, not at its deadline
    return inst, net, scorer, arcs, rep.best


@pytest.mark.parametrize("seed", [0, 2])
def test_restarts_never_go_below_their_start_nor_above_the_optimum(seed):
    inst, net, scorer, arcs, best = _local_optimum(seed)
    exact = plan_exact(inst, time_limit_s=60)
    assert exact.proven_optimal
    out, sc, info = restart_search(scorer, arcs, best, deadline=time.perf_counter() + 30)
    assert not better(best, sc)
    assert eq10(inst, net, out) >= eq10(inst, net, arcs) - 1e-9
    assert eq10(inst, net, out) <= exact.objective * (1 + 1e-6) + 1e-9
    assert sc.t == pytest.approx(eq10(inst, net, out), rel=1e-6, abs=1e-9)
    # every UAV's flight is a path of the network (each arc starts where the last ended)
    assert np.array_equal(net.arc_from[out[:, 1:]], net.arc_to[out[:, :-1]])
    # it ran until RESTARTS_FRUITLESS restarts in a row found nothing (the deadline is far)
    assert info["restarts"] >= RESTARTS_FRUITLESS + info["kept"] - 1 and info["tried"] > info["restarts"]


def test_restarts_are_deterministic_for_a_seed():
    _, _, scorer, arcs, best = _local_optimum(0)
    a, sa, ia = restart_search(scorer, arcs, best, deadline=time.perf_counter() + 30, seed=3)
    b, sb, ib = restart_search(scorer, arcs, best, deadline=time.perf_counter() + 30, seed=3)
    assert np.array_equal(a, b) and sa.t == sb.t and ia == ib


def test_a_past_deadline_or_a_stop_means_no_restart():
    _, _, scorer, arcs, best = _local_optimum(0)
    out, sc, info = restart_search(scorer, arcs, best, deadline=time.perf_counter() - 1.0)
    assert info["restarts"] == 0 and out is arcs and sc is best
    out, sc, info = restart_search(scorer, arcs, best, deadline=time.perf_counter() + 30, stop=lambda: True)
    assert info["restarts"] == 0 and sc is best


def test_optimized_restarts_only_where_its_plan_is_far_from_the_bound(monkeypatch):
    inst = evacuation_waves(**WAVES_SMALL)
    rows = {}
    for gap in (-1.0, 1.0):  # every stale search restarts / none does
        monkeypatch.setattr(optimized, "RESTART_MIN_GAP", gap)
        res = optimized.plan_optimized(inst, time_limit_s=20, workers=1)
        rows[gap] = [h for h in res.report["history"] if h.get("stage") == "restarts"]
        assert res.report["local_search"]["stale"]  # a local optimum well before the 20 s
        if gap < 0:
            assert rows[gap] and rows[gap][0]["restarts"] >= 1
    assert rows[1.0] == []

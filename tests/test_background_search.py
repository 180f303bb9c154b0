"""The local search in a thread during stage 1 (:mod:`pipeline.planning.background_search`):
on a sparse wave instance it ends with a feasible plan scored exactly, never below the
repaired rounding it was offered; where the rounding serves every pair it solves no LP;
an error in the thread reaches the caller; ``optimized`` with two workers compares its
plan as a candidate and is never below its one-worker self's candidates."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from instances import WAVES_SMALL, checker_problems, eq10, small, solved_path_master

from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.background_search import BackgroundSearch
from pipeline.planning.local_search import PlanScorer, better, repair_cover
from pipeline.planning.optimized import paper_rounding_of, plan_optimized
from pipeline.planning.random_instance import evacuation_waves
from pipeline.planning.rounding import plan_from_arcs, tail_plan

#: a wave instance whose LP's paper rounding leaves servable pairs unserved
SPARSE = {**WAVES_SMALL, "n_areas": 30, "n_zones": 12, "steps": 30, "drones": 4, "battery_steps": 6, "window_steps": 5}


def _offer_of(inst):
    cut, net, master, r, _ = solved_path_master(inst)
    lam = master.path_flows(r.x)
    return cut, net, (lam, list(master.path_arcs))


def _thread_alive() -> bool:
    return any(th.name == "uavcover-background-search" and th.is_alive() for th in threading.enumerate())


def _wait_until(cond, seconds: float = 5.0) -> None:
    """Poll ``cond`` every 50 ms for at most ``seconds`` (the assertions after it decide)."""
    end = time.perf_counter() + seconds
    while not cond() and time.perf_counter() < end:
        time.sleep(0.05)


def test_on_a_sparse_instance_the_thread_climbs_from_the_repaired_rounding_to_a_feasible_plan():
    inst = evacuation_waves(**SPARSE)
    cut, net, payload = _offer_of(inst)
    rounded = paper_rounding_of(cut, net, payload)
    scorer = PlanScorer(cut, net, secondary="none")
    assert rounded is not None and scorer.zeros(rounded) > 0  # the case the thread is for
    fixed, _ = repair_cover(cut, net, rounded, deadline=time.perf_counter() + 30)
    start = PlanScorer(cut, net, secondary="none").score(fixed)
    bg = BackgroundSearch(scorer, deadline=time.perf_counter() + 30,
                          rounding=lambda p: paper_rounding_of(cut, net, p))
    bg.offer(payload, "paper rounding")
    time.sleep(5)
    got = bg.finish()
    assert got is not None
    arcs, sc, how = got
    assert how.startswith("paper rounding + cover repair")
    assert bg.report.taken == 1 and bg.report.kept == 1
    assert not better(start, sc) and sc.zeros == 0
    assert eq10(inst, net, arcs) == pytest.approx(sc.t, rel=1e-6, abs=1e-9)
    plan = tail_plan(inst, plan_from_arcs(net, arcs))
    assert checker_problems(inst, plan, allocate_spectrum(inst, plan).allocation, "optimized") == []


def test_where_the_rounding_serves_every_pair_the_thread_solves_no_lp():
    inst = small(1, n_areas=10, n_zones=8, n_sites=2, steps=12, drones=4, battery_steps=5)
    cut, net, payload = _offer_of(inst)
    scorer = PlanScorer(cut, net, secondary="none")
    assert scorer.zeros(paper_rounding_of(cut, net, payload)) == 0
    bg = BackgroundSearch(scorer, deadline=time.perf_counter() + 10, rounding=lambda p: paper_rounding_of(cut, net, p))
    bg.offer(payload, "paper rounding")
    _wait_until(lambda: bg.report.taken)
    assert bg.finish() is None
    assert bg.report.taken == 1 and scorer.evaluations == 0


def test_an_error_in_the_thread_reaches_finish_and_finish_stops_a_waiting_thread():
    inst = small(1, n_areas=10, n_zones=8, n_sites=2, steps=12, drones=4, battery_steps=5)
    cut, net, payload = _offer_of(inst)

    def broken(_):
        raise RuntimeError("rounding failed")

    bg = BackgroundSearch(PlanScorer(cut, net), deadline=time.perf_counter() + 60, rounding=broken)
    bg.offer(payload, "x")
    _wait_until(lambda: bg.report.taken)  # an offer not taken when finish() is called is dropped
    with pytest.raises(RuntimeError, match="rounding failed"):
        bg.finish()
    idle = BackgroundSearch(PlanScorer(cut, net), deadline=time.perf_counter() + 60, rounding=broken)
    t = time.perf_counter()
    assert idle.finish() is None and time.perf_counter() - t < 5
    assert not _thread_alive()


def test_optimized_with_two_workers_offers_stage_1s_roundings_and_keeps_the_best_candidate():
    inst = evacuation_waves(**SPARSE)
    res = plan_optimized(inst, time_limit_s=30, workers=2, threads=1)
    rows = [h for h in res.report["history"] if h.get("stage") == "background"]
    assert len(rows) == 1 and rows[0]["offers"] >= 1 and rows[0]["taken"] >= 1
    cands = next(h for h in res.report["history"] if h.get("stage") == "candidates")
    scored = [v for k, v in cands.items() if isinstance(v, float)]
    assert res.objective >= max(scored) * (1 - 1e-6) - 1e-9  # never below a candidate, the background's included
    assert any("background" in k for k in cands) == (rows[0]["t"] is not None)
    assert res.objective <= res.upper_bound * (1 + 1e-9)
    one = plan_optimized(inst, time_limit_s=30, workers=1, threads=1)
    assert not any(h.get("stage") == "background" for h in one.report["history"])
    assert np.isfinite(one.objective)


def test_a_run_that_fails_in_stage_1_leaves_no_background_thread(monkeypatch):
    from pipeline.errors import SolverError
    from pipeline.planning import optimized

    def failing(*a, **kw):
        raise SolverError("stage 1 failed", field="master")

    monkeypatch.setattr(optimized, "_search", failing)
    with pytest.raises(SolverError, match="stage 1 failed"):
        plan_optimized(evacuation_waves(**SPARSE), time_limit_s=30, workers=2, threads=1)
    _wait_until(lambda: not _thread_alive())
    assert not _thread_alive()


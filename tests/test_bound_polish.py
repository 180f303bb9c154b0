"""The bound's polish (issue 19): deflected subgradient steps on U(α, w), in the main
thread after stage 1 or in a thread during the final allocation; every bound it returns
is valid (never below the exact optimum) and never above its start."""

from __future__ import annotations

import functools
import threading
import time

import numpy as np
import pytest
from instances import PAPER_LITERAL_T, small

from pipeline.planning import optimized
from pipeline.planning.bound_polish import BoundPolish, DualPoint, better_point, polish_steps, polish_trace
from pipeline.planning.exact import plan_exact
from pipeline.planning.lagrangian import DualResult, capacity_value, dual_value, minimize_dual, normalise_weights
from pipeline.planning.network import build_network
from pipeline.planning.relaxation import build_master, cut_horizon
from pipeline.planning.start import start_sites
from pipeline.planning.stay_floor import stay_arcs, stay_floor


@functools.cache
def _case(seed: int):
    inst = small(seed, radio=PAPER_LITERAL_T)
    net = build_network(inst)
    return inst, net, plan_exact(inst, time_limit_s=30).objective


def _start(inst, net, theta: float = 1.0) -> DualPoint:
    """U at uniform w and α = θ·m_w: a poor start the steps can lower."""
    w = normalise_weights(inst, np.ones_like(inst.N))
    m, _ = capacity_value(inst, w, net.coverable())
    return DualPoint(dual_value(inst, net, theta * m, m)[0], theta * m, w)


@pytest.mark.parametrize("seed", [0, 3])
@pytest.mark.parametrize("deflection", [1.0, 0.2])
def test_deflected_steps_never_go_below_the_optimum(seed, deflection):
    inst, net, opt = _case(seed)
    start = _start(inst, net)
    dr = minimize_dual(inst, net, start.w, alpha0=start.alpha, target=0.5 * opt, iterations=300,
                       deflection=deflection, stall_steps=20, step_scale=4.0)
    assert opt - 1e-7 <= dr.bound <= start.bound + 1e-12
    # the multipliers returned reproduce the bound returned
    m, _ = capacity_value(inst, normalise_weights(inst, dr.w), net.coverable())
    assert dual_value(inst, net, dr.alpha, m)[0] == pytest.approx(dr.bound, rel=1e-9)


def test_polish_steps_lower_a_poor_start():
    inst, net, opt = _case(0)
    start = _start(inst, net)
    res = polish_steps(inst, net, start, target=0.5 * opt, time_limit_s=30.0)
    assert opt - 1e-7 <= res.bound < start.bound
    assert res.evaluations > 1


def test_a_set_stop_ends_the_steps_before_any_evaluation():
    inst, net, opt = _case(0)
    start = _start(inst, net)
    stop = threading.Event()
    stop.set()
    res = polish_steps(inst, net, start, target=0.0, time_limit_s=30.0, stop=stop)
    assert res.evaluations == 0 and res.bound == float("inf")


def test_the_thread_returns_a_valid_bound_when_stopped():
    inst, net, opt = _case(3)
    start = _start(inst, net)
    polish = BoundPolish(inst, net, start, target=0.0, deadline=time.perf_counter() + 60.0)
    time.sleep(0.5)
    t = time.perf_counter()
    res = polish.finish()
    assert time.perf_counter() - t < 5.0  # stopped after the evaluation in flight, not at the deadline
    assert res is not None and res.evaluations >= 1
    assert opt - 1e-7 <= res.bound <= start.bound + 1e-12


def test_a_failing_polish_raises_in_the_main_thread(monkeypatch):
    inst, net, _ = _case(0)

    def boom(*a, **k):
        raise RuntimeError("polish failed")

    monkeypatch.setattr("pipeline.planning.bound_polish.minimize_dual", boom)
    polish = BoundPolish(inst, net, _start(inst, net), target=0.0, deadline=time.perf_counter() + 5.0)
    with pytest.raises(RuntimeError, match="polish failed"):
        polish.finish()


def test_better_point_keeps_the_smaller_finite_bound():
    a = DualPoint(2.0, np.zeros(1), np.zeros(1))
    b = DualPoint(1.0, np.ones(1), np.ones(1))
    inf = DualPoint(float("inf"), np.zeros(1), np.zeros(1))
    assert better_point(a, b) is b and better_point(b, a) is b
    assert better_point(None, a) is a and better_point(inf, a) is a
    assert better_point(None, inf) is None and better_point(None, None) is None


def _state(budget: float = 60.0) -> optimized._State:
    return optimized._State(t0=time.perf_counter(), budget=budget)


class _R:
    """A stand-in for a master result: the restricted LP's value."""

    def __init__(self, objective: float) -> None:
        self.objective, self.x = objective, np.zeros(1)


class _Master:
    def __init__(self, inst, net) -> None:
        self.instance, self.net = inst, net


def test_the_polish_after_stage_1_runs_only_where_the_gap_is_wide():
    inst, net, opt = _case(0)
    st = _state()
    start = _start(inst, net)
    st.keep_dual(start.bound, start.alpha, start.w)
    master = _Master(inst, net)
    # restricted LP within POLISH_MIN_GAP of the bound: nothing to polish
    close = start.bound * (1 - 0.5 * optimized.POLISH_MIN_GAP)
    assert optimized._polish_bound(master, _R(close), st, 10.0, start.bound) == float("inf")
    assert not [h for h in st.history if h["stage"] == "bound-polish"]
    b = optimized._polish_bound(master, _R(0.5 * opt), st, 10.0, start.bound)
    assert opt - 1e-7 <= b < start.bound
    row = [h for h in st.history if h["stage"] == "bound-polish"][-1]
    assert row["bound"] == b and row["start"] == start.bound and row["evaluations"] > 1
    assert st.dual is not None and st.dual.bound == b  # the next polish starts there


def test_the_thread_during_the_allocation_needs_two_workers_and_a_gap():
    inst, net, opt = _case(3)
    st = _state()
    start = _start(inst, net)
    st.polish_thread = True
    assert optimized._start_polish(inst, net, st, start.bound, 0.0) is None  # no start point
    st.keep_dual(start.bound, start.alpha, start.w)
    st.polish_thread = False  # one worker (or no polish share)
    assert optimized._start_polish(inst, net, st, start.bound, 0.0) is None
    st.polish_thread = True
    assert optimized._start_polish(inst, net, st, start.bound, start.bound) is None  # no gap
    polish = optimized._start_polish(inst, net, st, start.bound, 0.5 * opt)
    assert polish is not None
    time.sleep(0.5)
    b = optimized._finish_polish(polish, st, start.bound)
    assert opt - 1e-7 <= b <= start.bound
    assert [h for h in st.history if h["stage"] == "bound-polish"][-1]["when"] == "during the final allocation"
    assert optimized._finish_polish(None, st, 1.5) == 1.5


def test_the_time_the_planning_leaves_goes_to_the_polish_where_the_gap_is_wide():
    """_polish_rest: only with a polish share, a start point, a plan more than
    POLISH_MIN_GAP below the bound and POLISH_REST_MIN_S left; then it polishes (to the
    deadline less a second, or until its steps run out) and returns a smaller bound that
    is still valid."""
    inst, net, opt = _case(0)
    start = _start(inst, net)
    st = _state(budget=optimized.POLISH_REST_MIN_S + 3.0)
    assert optimized._polish_rest(inst, net, st, start.bound, 0.5 * opt) == start.bound  # no start point
    st.keep_dual(start.bound, start.alpha, start.w)
    assert optimized._polish_rest(inst, net, st, start.bound, 0.5 * opt) == start.bound  # no polish share
    st.polish_rest = True
    close = start.bound * (1 - 0.5 * optimized.POLISH_MIN_GAP)
    assert optimized._polish_rest(inst, net, st, start.bound, close) == start.bound  # the plan is close
    assert optimized._polish_rest(inst, net, st, start.bound, float("nan")) == start.bound  # eq. (10) NaN
    assert not [h for h in st.history if h["stage"] == "bound-polish"]
    b = optimized._polish_rest(inst, net, st, start.bound, 0.5 * opt)
    assert opt - 1e-7 <= b < start.bound
    row = [h for h in st.history if h["stage"] == "bound-polish"][-1]
    assert row["when"] == "after the allocation" and row["bound"] == b and row["evaluations"] > 1
    short = _state(budget=optimized.POLISH_REST_MIN_S)  # under POLISH_REST_MIN_S left (a second is kept)
    short.polish_rest = True
    short.keep_dual(start.bound, start.alpha, start.w)
    assert optimized._polish_rest(inst, net, short, start.bound, 0.5 * opt) == start.bound


@pytest.mark.parametrize("workers", [1, 2])
def test_plan_optimized_polishes_only_with_a_share_and_stays_valid(workers, monkeypatch):
    """End to end on a small instance whose stage 1 is cut short: with a polish share the
    run reports its polish rows (after stage 1 with one worker), never a bound below the
    optimum; with ``polish_share=0`` no polish at all."""
    inst, _, opt = _case(0)
    monkeypatch.setattr(optimized, "POLISH_MIN_GAP", -1.0)  # polish whatever the gap stage 1 left
    real = optimized._column_generation

    def not_converged(master, st, *, stage, **kw):  # stage 1 converges on so small an instance
        r, bound, converged = real(master, st, stage=stage, **kw)
        return r, bound, converged and stage != 1

    monkeypatch.setattr(optimized, "_column_generation", not_converged)
    rows = {}
    for share in (0.0, 0.2):
        res = optimized.plan_optimized(inst, time_limit_s=20, polish_share=share, workers=workers)
        assert res.upper_bound >= opt * (1 - 1e-6) and res.objective <= opt * (1 + 1e-6)
        rows[share] = [h for h in res.report["history"] if h.get("stage") == "bound-polish"]
    assert rows[0.0] == []
    assert workers == 2 or any(r["when"] == "after stage 1" for r in rows[0.2])
    for r in rows[0.2]:
        assert r["bound"] <= r["start"] + 1e-12


def test_the_trace_is_the_running_minimum_at_even_fractions():
    res = DualResult(bound=1.0, alpha=np.zeros(1), w=np.zeros(1), evaluations=8, seconds=0.0,
                     history=[5.0, 4.0, 6.0, 3.0, 3.5, 2.0, 2.5, 1.0])
    assert polish_trace(res) == [4.0, 3.0, 2.0, 1.0]
    assert polish_trace(DualResult(1.0, np.zeros(1), np.zeros(1), 0, 0.0, [])) == []
    assert polish_trace(DualResult(1.0, np.zeros(1), np.zeros(1), 1, 0.0, [7.0])) == [7.0] * 4


def test_the_floor_bounds_keep_their_point_for_the_polish():
    inst, _, opt = _case(0)
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    master, _ = build_master(cut, net, "path")
    st = _state()
    assert optimized._floor_bounds(master, st) == float("inf")  # no floor: no bound, no row
    assert not [h for h in st.history if h["stage"] == "floor-bound"]
    floor = stay_floor(inst, time_limit_s=10.0)
    floor.arcs = stay_arcs(floor.plan, net)
    st.floor = floor
    b = optimized._floor_bounds(master, st)
    row = [h for h in st.history if h["stage"] == "floor-bound"][-1]
    assert b == min(row["bound"], row["alpha_bound"])
    assert opt - 1e-7 <= b < float("inf")
    assert st.dual is not None and st.dual.bound == pytest.approx(row["alpha_bound"], rel=1e-12)
    # the point kept reproduces its bound
    m, _ = capacity_value(cut, normalise_weights(cut, st.dual.w), net.coverable())
    assert dual_value(cut, net, st.dual.alpha, m)[0] == pytest.approx(st.dual.bound, rel=1e-9)


def test_the_polish_after_stage_1_leaves_to_the_thread_what_the_allocation_holds():
    st = _state(budget=600.0)
    st.reserve = 100.0
    assert st.polish_seconds(0.1) == pytest.approx(60.0)  # one worker: no thread, all of it now
    st.polish_thread = True
    assert st.polish_seconds(0.1) <= 0.0  # the allocation's 100 s cover it: nothing now
    st.reserve = 6.5  # a sparse instance: the allocation needs only its overhead
    assert st.polish_seconds(0.1) == pytest.approx(53.5)

"""Spread pair duals for the in-run bound and stage 1's stop rule (issue 19, session 7).

:func:`~pipeline.planning.spread_duals.spread_weights` solves the pooled path master with
more shares open: U*(w) at its w must be a valid bound (≥ the direct flow LP's optimum
and the exact MILP's), its LP ≥ the pooled LP's (a relaxation of it), and the pool and
the solver must be as before.  The stop rule stops a stalled stage 1 and not a
converging one; the column generation's ``stop`` hook ends the loop after its row."""

from __future__ import annotations

import time

import numpy as np
import pytest
from instances import flow_lp_value, late, small

from pipeline.planning import optimized
from pipeline.planning.coverage_dual import alpha_for_weights, effective_support
from pipeline.planning.exact import plan_exact
from pipeline.planning.network import build_network
from pipeline.planning.random_instance import evacuation_waves
from pipeline.planning.relaxation import _column_generation, build_master, cut_horizon
from pipeline.planning.spread_duals import covered_cells, spread_weights
from pipeline.planning.start import start_sites


def waves(seed: int):
    return evacuation_waves(n_areas=15, n_zones=8, n_sites=2, steps=14, drones=2, battery_steps=5,
                            window_steps=3, seed=seed, n_waves=2)


CASES = {
    "small0": lambda: small(0, steps=8, n_areas=5, n_zones=4),
    "late": lambda: late(small(1, steps=14), 6),
    "waves1": lambda: waves(1),
}
#: the cases whose exact MILP optimum is also checked (small enough for plan_exact in a few s)
EXACT = {"small0"}


def _pooled(inst, rounds: int):
    """The path master with a one-zone share pool after ``rounds`` column-generation
    rounds (or fewer, if it converges), and its last solve."""
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    m = build_master(cut, net, "path", share_pool=1)[0]
    hist: list[dict] = []
    r, _, _ = _column_generation(m, stage=1, deadline=time.perf_counter() + 30, gap_tol=1e-9, rc_tol=1e-9,
                                 history=hist, best_bound=float("inf"),
                                 stop=lambda h: len(h) >= rounds)
    return cut, net, m, r


@pytest.mark.parametrize("case", list(CASES))
def test_u_star_at_the_spread_w_is_a_valid_bound_and_the_pool_is_restored(case):
    inst = CASES[case]()
    cut, net, m, r = _pooled(inst, 1)
    assert r is not None and r.optimal
    was_open, solver = m.pool.open.copy(), m.solver
    s0 = m.pool.col0
    sd = spread_weights(m, 30.0, zones=3)
    assert sd.w is not None and sd.status == "Optimal" and sd.support > 0
    assert sd.support == pytest.approx(effective_support(sd.w))
    # more shares open relax the pooled LP (same paths): its value is not lower
    assert sd.lp_value >= float(r.objective) - 1e-7
    assert sd.open_shares >= int(was_open.sum())
    # the pool as it was: the same shares open, only those with an upper bound 1, same solver
    assert np.array_equal(m.pool.open, was_open) and m.solver == solver
    hi = np.asarray(m.h.getLp().col_upper_)[s0 : s0 + m.pool.n_shares]
    assert np.array_equal(hi == 1.0, was_open)
    res = alpha_for_weights(cut, net, sd.w, time_limit_s=30)
    assert res.bound >= flow_lp_value(inst) * (1 - 1e-9)
    if case in EXACT:
        assert res.bound >= plan_exact(inst, time_limit_s=60).objective * (1 - 1e-9)


def _open_during(m, zones):
    """The pool's open shares while :func:`spread_weights` solves (and after it)."""
    opened = []
    orig = m.use_solver

    def spy(name):
        opened.append(m.pool.open.copy())
        orig(name)

    m.use_solver = spy
    sd = spread_weights(m, 30.0, zones=zones)
    return opened[0], sd


def test_spread_weights_opens_only_covered_zones_and_the_q_best():
    inst = waves(1)
    _, net, m, _ = _pooled(inst, 1)
    before = m.pool.open.copy()
    cov = covered_cells(m)
    during, _ = _open_during(m, 2)
    during &= ~before
    model = m.model
    assert during.any()
    # every share opened is on a (k,z) a path covers, and at most 2 per (a,k) were added
    assert cov[model.s_k[during], model.s_z[during]].all()
    ak = model.s_a[during] * inst.steps + model.s_k[during]
    assert np.bincount(ak).max() <= 2


def test_spread_weights_by_default_opens_every_share_and_closes_them_again():
    inst = waves(1)
    _, _, m, r = _pooled(inst, 1)
    before = m.pool.open.copy()
    assert not before.all()
    during, sd = _open_during(m, None)
    assert during.all() and sd.open_shares == m.pool.n_shares
    assert np.array_equal(m.pool.open, before)
    assert sd.lp_value >= float(r.objective) - 1e-7


def _rows(objs, bounds):
    return [{"stage": "floor"}] + [{"stage": 1, "objective": o, "bound": b} for o, b in zip(objs, bounds, strict=True)]


def test_stage1_stalled_on_hand_made_histories():
    # stalled: +0.5 % LP and −0.2 % bound over the last two rounds
    assert optimized.stage1_stalled(_rows([0.1, 0.2, 0.300, 0.3010, 0.3015], [0.9, 0.5, 0.401, 0.4005, 0.4002]))
    # the LP still rising 2 % a round: not stalled (a converging master)
    assert not optimized.stage1_stalled(_rows([0.1, 0.2, 0.30, 0.306, 0.312], [0.9, 0.5, 0.40, 0.40, 0.40]))
    # the bound still falling 3 %: not stalled
    assert not optimized.stage1_stalled(_rows([0.30, 0.30, 0.30], [0.43, 0.415, 0.40]))
    # too few rounds, an unknown bound, rows of other stages ignored
    assert not optimized.stage1_stalled(_rows([0.3, 0.3], [0.4, 0.4]))
    assert not optimized.stage1_stalled(_rows([0.3, 0.3, 0.3], [float("inf")] * 3))
    assert not optimized.stage1_stalled(_rows([0.3, 0.3], [0.4, 0.4]) + [{"stage": 2, "objective": 0.3,
                                                                           "bound": 0.4}])


def test_the_stop_hook_ends_the_column_generation_after_its_row():
    inst = waves(1)
    cut, _ = cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)

    def run(stop):
        m = build_master(cut, net, "path", share_pool=1)[0]
        hist: list[dict] = []
        out = _column_generation(m, stage=1, deadline=time.perf_counter() + 60, gap_tol=1e-9, rc_tol=1e-9,
                                 history=hist, best_bound=float("inf"), stop=stop)
        return out, hist

    (r_free, _, conv_free), h_free = run(None)
    assert conv_free and len(h_free) >= 3  # this master needs several rounds
    # never true: the same rounds and the same LP value as without the hook
    (r_no, _, conv_no), h_no = run(lambda h: False)
    assert conv_no and len(h_no) == len(h_free) and float(r_no.objective) == pytest.approx(float(r_free.objective))
    # stop after the second row: two rounds, not converged
    seen: list[int] = []
    (_, _, conv2), h2 = run(lambda h: seen.append(len(h)) or len(h) >= 2)
    assert not conv2 and len(h2) == 2 and seen == [1, 2]


def test_optimized_with_a_pool_tries_the_spread_w_first_and_stays_valid(monkeypatch):
    """``plan_optimized`` with a share pool and stage 1 cut short (one round): the spread
    LP is solved, its w is the α bound's first candidate, and the bound is ≥ the LP
    optimum and the exact optimum; without ``spread_share`` no spread LP is solved.  (The
    spread LP runs only with ``open_zones=None``: by default stage 1 itself has the
    zones open, tests/test_open_zones.py.)"""
    inst = small(0, steps=8, n_areas=5, n_zones=4)
    cg = optimized.relaxation_cg

    def one_round(master, *, stage, deadline, **kw):
        return cg(master, stage=stage, deadline=time.perf_counter() if stage == 1 else deadline, **kw)

    monkeypatch.setattr(optimized, "relaxation_cg", one_round)
    # the stay plan is this instance's optimum: with its columns the first master certifies
    # it and no spread LP is needed (tests/test_open_zones.py)
    monkeypatch.setattr(optimized, "_add_stay_columns", lambda *a: 0)
    monkeypatch.setattr(optimized.full_milp, "MAX_COLUMNS", 0)  # the column generation's bounds only
    res = optimized.plan_optimized(inst, time_limit_s=8, alpha_share=0.2, spread_share=0.1, share_pool=1,
                                   open_zones=None)
    hist = res.report["history"]
    spread = [h for h in hist if h.get("stage") == "spread-lp"]
    alpha = [h for h in hist if h.get("stage") == "alpha"]
    assert len(spread) == 1 and spread[0]["status"] == "Optimal" and spread[0]["support"] > 0
    assert alpha and alpha[0]["w"] == "spread-lp"
    assert res.report["lp_bound"] <= min(h["bound"] for h in alpha) + 1e-12
    assert res.report["lp_bound"] >= flow_lp_value(inst) * (1 - 1e-9)
    assert res.report["lp_bound"] >= plan_exact(inst, time_limit_s=60).objective * (1 - 1e-9)
    off = optimized.plan_optimized(inst, time_limit_s=8, alpha_share=0.2, spread_share=0.0, share_pool=1,
                                   open_zones=None)
    assert not [h for h in off.report["history"] if h.get("stage") == "spread-lp"]

"""Certified bounds for every leximin level (pipeline.planning.level_bounds, issue 19).

P_ℓ (max t over all plans with the pairs fixed before level ℓ held at their values) is
solved exactly as a MILP on small instances (the flow MILP with the fixed pairs' rows
μ̄ ≥ t_j), and its LP relaxation gives the duals at which U_ℓ must equal the LP value
(strong duality: this pins the unnormalised scaling and the − Σ w'·t_j term)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.sparse as sp
from instances import small

from pipeline.planning import highs
from pipeline.planning.coverage_dual import CoverageMaster
from pipeline.planning.exact import plan_exact
from pipeline.planning.flow_model import ROW_MAXMIN, build_model, dual_multipliers
from pipeline.planning.lagrangian import greedy_fleet, lagrangian_bound
from pipeline.planning.level_bounds import (
    certify_level,
    certify_levels,
    level_bound,
    level_conditions,
    level_multipliers,
    unnormalised_bound,
)
from pipeline.planning.network import build_network
from pipeline.planning.objectives import Objective, allocate
from pipeline.planning.relaxation import build_master
from pipeline.planning.run import run_strategy

#: the cases: (instance, flights) where the leximin levels are the exact ones over plans
#: (leximin_milp through plan_exact, 3-5 s each) or a greedy plan's (more levels)
CASES = {"exact-a": (dict(seed=0, steps=6, n_areas=4, n_zones=4), "exact"),
         "exact-b": (dict(seed=1, steps=8, n_areas=5), "exact"),
         "greedy": (dict(seed=1), "greedy")}


@functools.cache
def _leximin_case(name: str):
    kw, flights = CASES[name]
    inst = small(**kw)
    net = build_network(inst)
    if flights == "exact":
        plan = plan_exact(inst, objective=Objective("leximin"), time_limit_s=60).plan
    else:
        plan = greedy_fleet(inst, net, np.ones((inst.steps, inst.n_zones)))
    alloc = allocate(inst, plan, Objective("leximin"))
    return inst, net, alloc, plan


def _solve_P(inst, net, mult, integral: bool):
    """P_ℓ as the flow model: the fixed pairs' max-min rows lose t and get μ̄ ≥ t_j."""
    m = build_model(inst, network=net, integral=integral)
    srv_a, srv_k = np.nonzero(inst.servable())
    r0, _ = m.rows[ROW_MAXMIN]
    fx = mult.fixed[srv_a, srv_k]
    rows = r0 + np.flatnonzero(fx)
    A = sp.lil_matrix(m.A)
    for r in rows:
        A[r, m.t_col] = 0.0
    lo = m.row_lo.copy()
    lo[rows] = mult.t_fixed[srv_a, srv_k][fx] * (1 - 1e-9)
    r = highs.solve(m.c, sp.csc_matrix(A), lo, m.row_hi, m.col_lo, m.col_hi,
                    integrality=m.integrality if integral else None, mip_gap=1e-9 if integral else None,
                    solver="choose" if integral else "simplex")
    assert r.optimal
    return m, r


def test_unnormalised_bound_is_the_scaled_lagrangian_bound():
    inst = small(0)
    net = build_network(inst)
    rng = np.random.default_rng(1)
    alpha = rng.uniform(0, 2, (inst.steps, inst.n_zones))
    v = rng.uniform(0, 3, inst.N.shape) * inst.servable()
    S = float(v.sum())
    assert S > 1.5
    U = unnormalised_bound(inst, net, alpha, v)
    assert U == pytest.approx(S * lagrangian_bound(inst, net, alpha / S, v)["bound"], rel=1e-12)
    # Σ v = 1: U_ℓ with w' = 0 is today's level-1 formula U(α, w)
    w = v / S
    fixed = np.zeros(inst.N.shape, dtype=bool)
    assert level_bound(inst, net, alpha, w, np.zeros_like(w), fixed, np.zeros_like(w)) == pytest.approx(
        lagrangian_bound(inst, net, alpha, w)["bound"], rel=1e-12)


def test_level_bound_at_the_conditional_lp_duals_is_its_lp_value():
    inst, net, alloc, _ = _leximin_case("greedy")
    checked = 0
    for lv in alloc.levels[1:4]:
        mult = level_multipliers(inst, alloc.info, int(lv["level"]))
        assert mult is not None and mult.fixed.any()
        m, r = _solve_P(inst, net, mult, integral=False)
        alpha, w_all = dual_multipliers(m, r.row_dual, inst)
        U = level_bound(inst, net, alpha, np.where(mult.fixed, 0.0, w_all), np.where(mult.fixed, w_all, 0.0),
                        mult.fixed, mult.t_fixed)
        assert U == pytest.approx(r.objective, rel=1e-6)
        assert U >= lv["value"] * (1 - 1e-7)
        checked += 1
    assert checked == 3


@pytest.mark.parametrize("case", sorted(CASES))
def test_level_bounds_bound_the_exact_conditional_optimum(case):
    inst, net, alloc, _ = _leximin_case(case)
    assert len(alloc.levels) >= 3
    cm = CoverageMaster(inst, net)
    rng = np.random.default_rng(len(case))
    srv = inst.servable()
    for lv in alloc.levels[:3]:
        mult = level_multipliers(inst, alloc.info, int(lv["level"]))
        assert mult is not None
        _, r = _solve_P(inst, net, mult, integral=True)
        opt = float(r.objective)
        assert opt >= lv["value"] * (1 - 1e-6)  # the planner's plan is feasible for P_ℓ
        cert = certify_level(inst, net, mult, master=cm, time_limit_s=10)
        assert cert.bound >= opt * (1 - 1e-7)
        for _ in range(2):  # weak duality: ANY α, w, w' ≥ 0
            alpha = rng.uniform(0, 1, (inst.steps, inst.n_zones))
            w = rng.uniform(0, 1, inst.N.shape) * (srv & ~mult.fixed)
            wf = rng.uniform(0, 2, inst.N.shape) * mult.fixed
            assert level_bound(inst, net, alpha, w, wf, mult.fixed, mult.t_fixed) >= opt * (1 - 1e-7)


def test_certify_levels_reports_every_level_and_why_not():
    inst, net, alloc, _ = _leximin_case("greedy")
    n = len(alloc.levels)
    assert n >= 3
    done = certify_levels(inst, net, alloc, level1_bound=0.7, time_limit_s=60.0)
    assert [lv["level"] for lv in done] == list(range(1, n + 1))
    assert done[0]["bound"] == 0.7 and done[0]["gap"] == pytest.approx(1 - alloc.objective / 0.7)
    for lv in done[1:]:
        assert lv["bound"] is not None and lv["bound"] >= lv["value"]
        assert lv["gap"] == pytest.approx(1 - lv["value"] / lv["bound"])
    none = certify_levels(inst, net, alloc, level1_bound=float("inf"), time_limit_s=0.0)
    assert none[0]["bound"] is None and none[0]["gap"] is None
    assert all(lv["bound"] is None and lv["bound_reason"].startswith("time limit") for lv in none[1:])


@pytest.mark.parametrize("case", sorted(CASES))
def test_conditional_master_bounds_are_valid_and_tight(case):
    inst, net, alloc, plan = _leximin_case(case)
    master, _ = build_master(inst, net, "path")
    levels = certify_levels(inst, net, alloc, level1_bound=float("inf"), time_limit_s=60.0, master=master, plan=plan)
    assert len(levels) == len(alloc.levels) >= 3
    for lv in levels[1:4]:
        assert lv["bound_multipliers"].startswith("conditional master")
        fixed, t_fixed = level_conditions(inst, alloc.info, int(lv["level"]))
        mult = level_multipliers(inst, alloc.info, int(lv["level"]))
        assert mult is not None and np.array_equal(mult.fixed, fixed) and np.array_equal(mult.t_fixed, t_fixed)
        _, r = _solve_P(inst, net, mult, integral=True)
        assert lv["bound"] >= r.objective * (1 - 1e-7)
        if case == "exact-b":  # its LP relaxations are integral at these levels: U_ℓ = OPT(P_ℓ)
            assert lv["bound"] == pytest.approx(r.objective, rel=1e-5)
            assert lv["gap"] == pytest.approx(0.0, abs=1e-5)


def test_optimized_reports_a_bound_and_gap_per_level():
    inst = small(1)
    out = run_strategy(inst, "optimized", objective=Objective("leximin"), time_limit_s=20)
    levels = out.report["levels"]
    assert len(levels) >= 2 and all("gap" in lv for lv in levels)
    assert levels[0]["bound"] == pytest.approx(out.extra["upper_bound"])
    certified = [lv for lv in levels[1:] if lv["bound"] is not None]
    assert certified, levels
    for lv in certified:
        assert lv["bound"] >= lv["value"] and 0.0 <= lv["gap"] <= 1.0
    for lv in levels[1:]:
        assert lv["bound"] is not None or lv["bound_reason"]

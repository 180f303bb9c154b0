"""The best α for a fixed w (:mod:`pipeline.planning.coverage_dual`, issue 19).

U*(w) = min_α U(α, w) from the coverage master is checked against the same LP written
directly over the flight network's arcs (an independent HiGHS solve, no paths); every
bound is ≥ the exact MILP optimum and ≥ the LP relaxation's optimum; at the direct flow
LP's own duals w, U*(w) is the LP optimum; the outer loop over w never raises its bound."""

from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.sparse as sp
from instances import RADIOS, flow_lp_value, late, small

from pipeline.errors import InstanceError
from pipeline.planning import highs
from pipeline.planning.coverage_dual import (
    WEIGHT_STEPS,
    CoverageMaster,
    LayeredPricer,
    alpha_for_weights,
    improve_weights,
)
from pipeline.planning.dual_search import evaluate, trace_paths
from pipeline.planning.exact import plan_exact
from pipeline.planning.flow_model import build_model, dual_multipliers
from pipeline.planning.instance import COVER, Instance
from pipeline.planning.lagrangian import capacity_value, lagrangian_bound, normalise_weights
from pipeline.planning.network import build_network, longest_path, network_rows
from pipeline.planning.random_instance import evacuation_waves

CASES = {
    "seed0": lambda: small(0),
    "seed3": lambda: small(3),
    "seed2-paper-literal": lambda: small(2, radio=RADIOS["paper-literal"]),
    "seed1-late4": lambda: late(small(1, steps=10), 4),
    "seed5-late6-paper-literal": lambda: late(small(5, steps=12, radio=RADIOS["paper-literal"]), 6),
}


def direct_coverage_lp(inst: Instance, w: np.ndarray) -> float:
    """max Σ m_w(k,z)·u(k,z), u(k,z) ≤ Σ_b cover(k,z,b), 0 ≤ u ≤ 1, over the fleet flow
    of the flight network's arcs (network_rows: eqs. 1-5), by simplex: no paths."""
    net = build_network(inst)
    m, _ = capacity_value(inst, normalise_weights(inst, w), net.coverable())
    M, lo, hi = network_rows(net, inst.drones)
    K, Z = m.shape
    cov = net.arc_kind == COVER
    n_arc = net.n_arcs
    C = sp.coo_matrix((-np.ones(int(cov.sum())), (net.arc_k[cov] * Z + net.arc_z[cov], np.flatnonzero(cov))),
                      shape=(K * Z, n_arc))
    A = sp.vstack([sp.hstack([M, sp.csr_matrix((M.shape[0], K * Z))]), sp.hstack([C, sp.eye(K * Z)])])
    r = highs.solve(np.r_[np.zeros(n_arc), m.ravel()], A, np.r_[lo, np.full(K * Z, -np.inf)],
                    np.r_[hi, np.zeros(K * Z)], np.zeros(n_arc + K * Z), np.r_[np.full(n_arc, np.inf), np.ones(K * Z)],
                    solver="simplex")
    assert r.optimal
    return float(r.objective)


def lp_duals(inst: Instance) -> tuple[float, np.ndarray, np.ndarray]:
    """(the direct flow LP's optimum, its α, its w)."""
    model = build_model(inst, network=build_network(inst))
    r = highs.solve(model.c, model.A, model.row_lo, model.row_hi, model.col_lo, model.col_hi, solver="simplex")
    assert r.optimal and r.row_dual is not None
    a, w = dual_multipliers(model, r.row_dual, inst)
    return float(r.objective), a, w


@pytest.mark.parametrize("case", list(CASES))
def test_u_star_is_the_direct_coverage_lp_and_a_valid_bound(case):
    inst = CASES[case]()
    net = build_network(inst)
    w = np.random.default_rng(7).random(inst.N.shape)
    res = alpha_for_weights(inst, net, w, time_limit_s=60)
    assert res.converged
    direct = direct_coverage_lp(inst, w)
    # the small master's value and the evaluated U(α, w) at its duals both equal the LP
    assert res.lp_value == pytest.approx(direct, rel=1e-6, abs=1e-9)
    assert res.bound == pytest.approx(direct, rel=1e-6, abs=1e-9)
    # the reported α gives exactly the reported bound, by the independent formula
    assert lagrangian_bound(inst, net, res.alpha, res.w)["bound"] == pytest.approx(res.bound, rel=1e-9)
    assert res.bound >= flow_lp_value(inst) * (1 - 1e-9)
    assert res.bound >= plan_exact(inst, time_limit_s=60).objective * (1 - 1e-9)


@pytest.mark.parametrize("case", list(CASES))
def test_at_the_lp_duals_u_star_is_the_lp_optimum(case):
    inst = CASES[case]()
    net = build_network(inst)
    lp, alpha_lp, w_lp = lp_duals(inst)
    res = alpha_for_weights(inst, net, w_lp, time_limit_s=60)
    assert res.converged
    assert res.bound == pytest.approx(lp, rel=1e-6)
    assert res.bound >= lp * (1 - 1e-9)
    # and never above U at the LP's own α (U* is the min over α)
    assert res.bound <= lagrangian_bound(inst, net, alpha_lp, w_lp)["bound"] * (1 + 1e-9)


def test_master_duals_price_like_the_dual_formula():
    """Σ_r n_r·π_r + Σ (m − α)⁺ at the master's duals = its value (signs of HiGHS' duals)."""
    inst = small(3)
    net = build_network(inst)
    w = normalise_weights(inst, np.ones_like(inst.N))
    m, _ = capacity_value(inst, w, net.coverable())
    cm = CoverageMaster(inst, net)
    cm.set_weights(m)
    ev = evaluate(cm, m, w)
    cm.add_paths(ev.paths)
    r = cm.solve(10)
    alpha, pi, u = cm.duals(r)
    dual = float(np.dot(cm.site_uavs, pi) + np.maximum(m - alpha, 0.0).sum())
    assert dual == pytest.approx(r.objective, rel=1e-9, abs=1e-12)
    assert (u >= 0).all() and (u <= 1).all()


@pytest.mark.parametrize("method", WEIGHT_STEPS)
@pytest.mark.parametrize("case", ["seed0", "seed2-paper-literal", "seed1-late4"])
def test_outer_loop_bound_never_rises_and_stays_valid(case, method):
    inst = CASES[case]()
    net = build_network(inst)
    exact = plan_exact(inst, time_limit_s=60).objective
    lp = flow_lp_value(inst)
    w0 = np.random.default_rng(1).random(inst.N.shape)
    ws = improve_weights(inst, net, w0, target=exact, time_limit_s=10, steps=8, method=method)
    bounds = [h["bound"] for h in ws.history]
    assert all(b1 <= b0 + 1e-12 for b0, b1 in zip(bounds, bounds[1:]))
    assert ws.bound == bounds[-1]
    assert ws.bound < ws.first.bound  # the steps in w lowered it on these instances
    assert ws.bound >= lp * (1 - 1e-9) >= exact * (1 - 1e-9)
    assert lagrangian_bound(inst, net, ws.alpha, ws.w)["bound"] == pytest.approx(ws.bound, rel=1e-9)


def test_free_start_network_and_unknown_step_are_refused_with_a_reason():
    inst = small(0)
    with pytest.raises(InstanceError, match="free_start"):
        CoverageMaster(inst, build_network(inst, free_start=True))
    with pytest.raises(InstanceError, match="method"):
        improve_weights(inst, build_network(inst), np.ones_like(inst.N), target=0.0, time_limit_s=5, method="newton")


def test_optimized_opt_in_alpha_bound_is_valid_and_not_above_the_masters(monkeypatch):
    """``plan_optimized(alpha_share > 0)``: after a stage 1 cut short (one master round),
    the best α for its w gives a certified bound ≤ the master's U, ≥ the LP optimum and
    ≥ the exact optimum; the bound reported is the least of the master's, the α bound's,
    the stay floor's (both at its w) and the polish's; alpha_share = 0 runs no stage-1
    coverage LP."""
    from pipeline.planning import optimized

    inst = evacuation_waves(n_areas=6, n_zones=5, n_sites=2, steps=12, drones=2, battery_steps=4, window_steps=3,
                            seed=1, n_waves=2, first_step=3, spacing_m=700, cutoff_m=1500)
    cg = optimized.relaxation_cg
    master_bounds: list[float] = []

    def one_round(master, *, stage, deadline, **kw):
        out = cg(master, stage=stage, deadline=time.perf_counter() if stage == 1 else deadline, **kw)
        if stage == 1:
            master_bounds.append(out[1])
        return out

    monkeypatch.setattr(optimized, "relaxation_cg", one_round)
    # the column generation's bounds only: the whole MILP's (below the LP) is tests/test_full_milp.py's
    monkeypatch.setattr(optimized.full_milp, "MAX_COLUMNS", 0)
    res = optimized.plan_optimized(inst, time_limit_s=6, alpha_share=0.2)
    rows = [h for h in res.report["history"] if h.get("stage") == "alpha"]
    assert len(rows) == 1 and rows[0]["rounds"] >= 1
    assert rows[0]["converged"] and rows[0]["bound"] < master_bounds[0]
    # the stay floor's U at its w is a bound candidate after the search too (sparse8)
    # (and the best α at that w: 1.2146 here, below the floor's 1.2739 and the α bound's)
    floor_rows = [b for h in res.report["history"] if h.get("stage") == "floor-bound"
                  for b in (h["bound"], h["alpha_bound"])]
    assert len(floor_rows) == 2
    # and the polish from the best of them (session 18: after stage 1, or in a thread
    # during the final allocation), never above its start
    polish = [h for h in res.report["history"] if h.get("stage") == "bound-polish"]
    assert all(h["bound"] <= h["start"] + 1e-12 for h in polish)
    assert res.report["lp_bound"] == pytest.approx(
        min(master_bounds[0], rows[0]["bound"], *floor_rows, *(h["bound"] for h in polish)))
    assert res.report["lp_bound"] >= flow_lp_value(inst) * (1 - 1e-9)
    assert res.report["lp_bound"] >= plan_exact(inst, time_limit_s=60).objective * (1 - 1e-9)
    off = optimized.plan_optimized(inst, time_limit_s=6, alpha_share=0.0)
    assert not [h for h in off.report["history"] if h.get("stage") == "alpha"]


@pytest.mark.parametrize("case", list(CASES))
def test_layered_pricer_gives_the_longest_paths_of_the_per_arc_pass(case):
    """The vectorised pricing (:class:`LayeredPricer`) = network.longest_path's V and
    dual_search.trace_paths' paths, bit for bit (ties to the lowest arc: α = 0 and α
    on a coarse grid make many), and CoverageMaster.price = evaluate's U, P_r, paths."""
    inst = CASES[case]()
    net = build_network(inst)
    cm = CoverageMaster(inst, net)
    w = normalise_weights(inst, np.random.default_rng(3).random(inst.N.shape))
    m, _ = capacity_value(inst, w, net.coverable())
    rng = np.random.default_rng(11)
    cover = net.arc_kind == COVER
    for alpha in (np.zeros_like(m), m, np.round(4 * rng.random(m.shape)) / 4, m * rng.random(m.shape)):
        weight = np.where(cover, alpha[net.arc_k, net.arc_z], 0.0)
        _, V_old = longest_path(net, weight)
        V, arcs = LayeredPricer(net, cm.sites).solve(alpha)
        assert np.array_equal(V, V_old)
        old_paths = trace_paths(cm, weight, V_old)
        assert [i for i, _ in old_paths] == list(range(len(cm.sites)))
        assert all(np.array_equal(arcs[i], p) for i, p in old_paths)
        ev, pr = evaluate(cm, alpha, w), cm.price(alpha, m)
        # (evaluate re-normalises w: its m_w may differ from m in the last bit)
        assert pr.bound == pytest.approx(ev.bound, rel=1e-12) and np.array_equal(pr.path_value, ev.path_value)
        assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(pr.paths, ev.paths, strict=True))
        assert pr.bound == pytest.approx(lagrangian_bound(inst, net, alpha, w)["bound"], rel=1e-12)
